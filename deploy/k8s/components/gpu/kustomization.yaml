# The learner on a GPU node: one nvidia.com/gpu (the NVIDIA device plugin's resource) and --device=cuda.
# It needs a learner image that carries libtorch's CUDA libraries; deploy/build-images.sh builds the CPU
# one (deploy/README.md, "A GPU for the learner").
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - target:
      kind: StatefulSet
      name: hippo-learner
    patch: |-
      - op: test
        path: /spec/template/spec/containers/0/args/9
        value: --device=cpu
      - op: replace
        path: /spec/template/spec/containers/0/args/9
        value: --device=cuda
      - op: add
        path: /spec/template/spec/containers/0/resources/limits
        value:
          nvidia.com/gpu: 1
      - op: add
        path: /spec/template/spec/tolerations
        value:
          - key: nvidia.com/gpu
            operator: Exists
            effect: NoSchedule
