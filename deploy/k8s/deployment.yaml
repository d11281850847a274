# One pod per GPU: each replica holds one GPU and serves up to max_sessions sessions from it
# (capacity: deploy/README.md). Sessions are stateful WebSockets, so the ingress pins a browser to
# one replica (cookie affinity) and a rolling update lets old pods drain.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: apbr-server
  labels:
    app.kubernetes.io/name: apbr-server
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: apbr-server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: apbr-server
      annotations:
        # Prometheus' kubernetes_sd "pod" role with the usual relabelling reads these.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Open sessions get this long to finish after SIGTERM before the pod is killed.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      # GPU nodes are usually tainted so that only GPU work lands there.
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: apbr-server
          image: apbr-server:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["--config", "/etc/apbr/server.json"]
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            # The NVIDIA container toolkit mounts the driver's EGL/GL libraries only with
            # "graphics"; headless EGL needs them (compute alone gives CUDA only).
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: graphics,compute,utility
          resources:
            requests:
              cpu: "2"
              memory: 8Gi
            limits:
              memory: 16Gi
              nvidia.com/gpu: 1
          readinessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            # The first start may generate nothing (data roots are given), but EGL start-up on
            # a busy node can take seconds.
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /etc/apbr
              readOnly: true
            - name: datasets
              mountPath: /data
              readOnly: true
            - name: cache
              mountPath: /var/cache/apbr
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: apbr-server-config
        - name: datasets
          persistentVolumeClaim:
            claimName: apbr-datasets
            readOnly: true
        # XDG_CACHE_HOME (Mesa's shader cache, the sample when no data root is set).
        - name: cache
          emptyDir:
            sizeLimit: 2Gi
        # The root filesystem is read-only; scratch files go here.
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
