# hippo on Kubernetes: the replay server (StatefulSet, its episode log on a persistent volume), the
# learner (StatefulSet of one, checkpoints on a persistent volume) and the actors (a Deployment; scale
# its replicas). Actors reach replay and the learner over gRPC through their Services; iceoryx2 needs
# shared memory with replay and is off here. The write token comes from the Secret `hippo-token`
# (deploy/README.md, "Kubernetes"): this base never holds one.
#
#   kubectl create secret generic hippo-token --from-literal=HIPPO_TOKEN="$(openssl rand -hex 32)"
#   kubectl apply -k deploy/k8s/base
#   kubectl scale deployment/hippo-actor --replicas=6
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: hippo
    includeSelectors: false
resources:
  - replay.yaml
  - learner.yaml
  - actor.yaml
