# The replay server: one pod, its fsynced episode log under /data on a volume that outlives the pod, so
# a restarted replay serves every episode it acknowledged. gRPC on 50051, Prometheus /metrics on 9091
# (Service `hippo-replay`).
apiVersion: v1
kind: Service
metadata:
  name: hippo-replay
  labels:
    app.kubernetes.io/name: hippo-replay
spec:
  selector:
    app.kubernetes.io/name: hippo-replay
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9091
      targetPort: metrics
---
# The StatefulSet's governing Service (stable pod DNS names); clients use `hippo-replay`.
apiVersion: v1
kind: Service
metadata:
  name: hippo-replay-pods
  labels:
    app.kubernetes.io/name: hippo-replay
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: hippo-replay
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hippo-replay
  labels:
    app.kubernetes.io/name: hippo-replay
spec:
  serviceName: hippo-replay-pods
  replicas: 1                       # one log, one writer: replay does not shard
  selector:
    matchLabels:
      app.kubernetes.io/name: hippo-replay
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hippo-replay
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9091"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsUser: 10001            # the images' unprivileged user
        runAsGroup: 10001
        fsGroup: 10001              # makes the volume writable for it
      containers:
        - name: replay
          image: hippo/replay:local
          args:
            - --listen=0.0.0.0:50051
            - --metrics-listen=0.0.0.0:9091
            - --data-dir=/data/replay
            - --capacity-steps=1000000
            - --min-episodes=10
            - --no-ipc              # actors are other pods: gRPC only
          env:
            - name: RUST_LOG
              value: info
            - name: HIPPO_TOKEN
              valueFrom:
                secretKeyRef:
                  name: hippo-token
                  key: HIPPO_TOKEN
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9091
          # grpc.health.v1, which replay serves (kubelet's gRPC probe speaks plaintext; the TLS overlay
          # probes with hippo-health instead).
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 20
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: 250m
              memory: 512Mi
          volumeMounts:
            - name: data
              mountPath: /data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
