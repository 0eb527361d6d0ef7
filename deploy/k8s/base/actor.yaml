# Actors: each steps the task with the learner's newest snapshot and streams whole episodes to replay
# over gRPC. Stateless (a restarted actor takes a new id), so a Deployment: scale its replicas.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hippo-actor
  labels:
    app.kubernetes.io/name: hippo-actor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: hippo-actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hippo-actor
    spec:
      terminationGracePeriodSeconds: 20   # it closes its streams on SIGTERM
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: actor
          image: hippo/actor:local
          args: [run]
          env:
            - name: RUST_LOG
              value: info
            - name: HIPPO_TASK
              value: pendulum       # must match the task of the learner's --config
            - name: HIPPO_TRANSPORT
              value: grpc
            - name: HIPPO_REPLAY_URL
              value: http://hippo-replay:50051
            - name: HIPPO_LEARNER_URL
              value: http://hippo-learner:50052
            - name: HIPPO_TOKEN
              valueFrom:
                secretKeyRef:
                  name: hippo-token
                  key: HIPPO_TOKEN
          resources:
            requests:
              cpu: 500m
              memory: 128Mi
            limits:
              cpu: "1"
              memory: 512Mi
