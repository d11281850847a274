# The server's configuration (keys as in config/server.json, which documents them), mounted at
# /etc/apbr/server.json. tests/deploy checks that it names only keys the server knows.
# Behind the ingress the peer of every connection is the ingress controller, so the per-address
# session limit counts X-Forwarded-For's first address (trust_forwarded_for), which ingress-nginx
# sets; the server must then be reachable only through the ingress. For a token, mount a Secret
# and name its file in auth_token_file, or set APBR_AUTH_TOKEN from it (deploy/README.md "Security").
apiVersion: v1
kind: ConfigMap
metadata:
  name: apbr-server-config
  labels:
    app.kubernetes.io/name: apbr-server
data:
  server.json: |
    {
      "bind": "0.0.0.0",
      "port": 8080,
      "data_roots": ["/data"],
      "gpu_budget_mb": 12288,
      "session_budget_mb": 1024,
      "max_sessions": 16,
      "idle_timeout_s": 600,
      "jpeg_quality_moving": 75,
      "jpeg_quality_still": 95,
      "resolution_scale_moving": 0.5,
      "particle_cache_mb": 128,
      "brick_cache_mb": 256,
      "dataset_rescan_s": 10,
      "max_message_bytes": 1048576,
      "max_unacked_frames": 2,
      "max_messages_per_second": 240,
      "max_image_size": 4096,
      "max_sessions_per_address": 16,
      "trust_forwarded_for": true,
      "allowed_origins": [],
      "auth_token_file": "",
      "tls_cert_file": "",
      "tls_key_file": "",
      "static_root": "/usr/share/apbr/client-web",
      "log_level": "info"
    }
