# ingress-nginx in front of the replicas. WebSockets pass through ingress-nginx unchanged; what
# must be set is how long an idle connection may stay open (default 60 s, far shorter than a
# viewing session) and which replica a browser returns to: a session lives in one server.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: apbr-server
  labels:
    app.kubernetes.io/name: apbr-server
  annotations:
    # At least the server's idle_timeout_s (configmap.yaml), so the server, not the proxy,
    # decides when a quiet session ends.
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"
    # Cookie affinity: the page, its API calls and its WebSocket reach the same replica.
    nginx.ingress.kubernetes.io/affinity: cookie
    nginx.ingress.kubernetes.io/affinity-mode: persistent
    nginx.ingress.kubernetes.io/session-cookie-name: apbr-route
    nginx.ingress.kubernetes.io/session-cookie-max-age: "86400"
    # Client messages are at most max_message_bytes (1 MiB).
    nginx.ingress.kubernetes.io/proxy-body-size: 1m
    # Frames are streamed as they are made: no buffering in the proxy.
    nginx.ingress.kubernetes.io/proxy-buffering: "off"
spec:
  ingressClassName: nginx
  tls:
    - hosts: [apbr.example.org]
      secretName: apbr-tls
  rules:
    - host: apbr.example.org
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: apbr-server
                port:
                  name: http
