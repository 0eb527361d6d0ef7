# The cluster overlay with the learner on a GPU node (components/gpu).
#
#   kubectl apply -k deploy/k8s/overlays/cluster-gpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../cluster
components:
  - ../../components/gpu
