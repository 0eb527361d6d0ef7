# The base for a real cluster: its own namespace, the images from your registry, and TLS on every gRPC
# link (replay and the learner serve TLS; the learner and the actors verify them against the CA). The
# TLS material comes from the Secret `hippo-tls` (deploy/README.md, "Kubernetes"): a certificate whose
# names include hippo-replay, hippo-learner and localhost (the probes), its key, and the CA.
#
#   kubectl create namespace hippo
#   kubectl -n hippo create secret generic hippo-token --from-literal=HIPPO_TOKEN="$(openssl rand -hex 32)"
#   kubectl -n hippo create secret generic hippo-tls --from-file=tls.crt --from-file=tls.key --from-file=ca.crt
#   kubectl apply -k deploy/k8s/overlays/cluster
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: hippo
resources:
  - ../../base
images:                             # where `docker push` put them (deploy/README.md)
  - name: hippo/replay
    newName: registry.example.com/hippo/replay
    newTag: local
  - name: hippo/learner
    newName: registry.example.com/hippo/learner
    newTag: local
  - name: hippo/actor
    newName: registry.example.com/hippo/actor
    newTag: local
patches:
  - path: tls.yaml
  # https:// on the learner's link to replay (its --replay flag, the third argument).
  - target:
      kind: StatefulSet
      name: hippo-learner
    patch: |-
      - op: test
        path: /spec/template/spec/containers/0/args/2
        value: --replay=http://hippo-replay:50051
      - op: replace
        path: /spec/template/spec/containers/0/args/2
        value: --replay=https://hippo-replay:50051
