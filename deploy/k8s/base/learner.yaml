# The learner: libtorch BPTT updates, snapshots for the actors, evaluation, checkpoints under /data on a
# volume (a restarted learner resumes from its newest checkpoint). gRPC on 50052, Prometheus /metrics on
# 9090 (Service `hippo-learner`).
apiVersion: v1
kind: Service
metadata:
  name: hippo-learner
  labels:
    app.kubernetes.io/name: hippo-learner
spec:
  selector:
    app.kubernetes.io/name: hippo-learner
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
---
apiVersion: v1
kind: Service
metadata:
  name: hippo-learner-pods
  labels:
    app.kubernetes.io/name: hippo-learner
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: hippo-learner
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hippo-learner
  labels:
    app.kubernetes.io/name: hippo-learner
spec:
  serviceName: hippo-learner-pods
  replicas: 1                       # one learner owns the run folder
  selector:
    matchLabels:
      app.kubernetes.io/name: hippo-learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hippo-learner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30   # time for the checkpoint it writes on SIGTERM
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: hippo/learner:local
          args:
            - --listen=0.0.0.0:50052
            - --metrics-listen=0.0.0.0:9090
            - --replay=http://hippo-replay:50051
            - --run-dir=/data/runs/learner
            - --config=configs/pendulum-rdpg.toml   # a preset inside the image (configs/*.toml)
            - --set=run.torch_threads=2
            - --set=run.publish_every_updates=50
            - --set=run.checkpoint_every_env_steps=2000
            - --set=run.eval_every_env_steps=4000
            - --device=cpu
          env:
            - name: RUST_LOG
              value: info
            - name: OMP_NUM_THREADS
              value: "2"
            - name: HIPPO_TOKEN
              valueFrom:
                secretKeyRef:
                  name: hippo-token
                  key: HIPPO_TOKEN
          ports:
            - name: grpc
              containerPort: 50052
            - name: metrics
              containerPort: 9090
          readinessProbe:
            grpc:
              port: 50052
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50052
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"              # run.torch_threads
              memory: 2Gi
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
            storage: 5Gi
