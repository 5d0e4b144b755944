# For clusters without the Prometheus adapter: the HPA scales on CPU utilisation instead of the
# requests in each pod (docs/deploy.md says how to choose the target).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - path: hpa-cpu.yaml
