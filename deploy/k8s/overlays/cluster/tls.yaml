# TLS on replay's and the learner's gRPC servers, https:// for their clients. kubelet's gRPC probe
# speaks plaintext only, so the probes run hippo-health (in every image) against https://localhost.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hippo-replay
spec:
  template:
    spec:
      containers:
        - name: replay
          env:
            - name: HIPPO_TLS_CERT
              value: /etc/hippo/tls/tls.crt
            - name: HIPPO_TLS_KEY
              value: /etc/hippo/tls/tls.key
            - name: HIPPO_TLS_CA
              value: /etc/hippo/tls/ca.crt
          readinessProbe:
            $patch: replace
            exec:
              command: [/usr/local/bin/hippo-health, https://localhost:50051]
            periodSeconds: 5
          livenessProbe:
            $patch: replace
            exec:
              command: [/usr/local/bin/hippo-health, https://localhost:50051]
            initialDelaySeconds: 20
            periodSeconds: 10
            failureThreshold: 6
          volumeMounts:
            - name: tls
              mountPath: /etc/hippo/tls
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: hippo-tls
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hippo-learner
spec:
  template:
    spec:
      containers:
        - name: learner
          env:
            - name: HIPPO_TLS_CERT
              value: /etc/hippo/tls/tls.crt
            - name: HIPPO_TLS_KEY
              value: /etc/hippo/tls/tls.key
            - name: HIPPO_TLS_CA
              value: /etc/hippo/tls/ca.crt
          readinessProbe:
            $patch: replace
            exec:
              command: [/usr/local/bin/hippo-health, https://localhost:50052]
            periodSeconds: 5
          livenessProbe:
            $patch: replace
            exec:
              command: [/usr/local/bin/hippo-health, https://localhost:50052]
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 6
          volumeMounts:
            - name: tls
              mountPath: /etc/hippo/tls
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: hippo-tls
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hippo-actor
spec:
  template:
    spec:
      containers:
        - name: actor
          env:
            - name: HIPPO_REPLAY_URL
              value: https://hippo-replay:50051
            - name: HIPPO_LEARNER_URL
              value: https://hippo-learner:50052
            - name: HIPPO_TLS_CA
              value: /etc/hippo/tls/ca.crt
          volumeMounts:
            - name: tls
              mountPath: /etc/hippo/tls
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: hippo-tls
            items:
              - key: ca.crt
                path: ca.crt
