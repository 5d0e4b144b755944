# The ARTEMIS planner on Kubernetes: Deployment, Service, PodDisruptionBudget and an HPA on the
# requests in each pod (through the Prometheus adapter: ../prometheus-adapter). The API key comes
# from the Secret `artemis-api-key` (key `api-key`), which is not shipped: create it first
# (docs/deploy.md). Overlays: ../overlays/cpu-hpa (no adapter), ../overlays/bundle-volume.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - pdb.yaml
  - hpa.yaml
# The image the Dockerfile builds (the demo bundle baked in); point it at your registry here or
# with `kustomize edit set image artemis-planner=REGISTRY/artemis-planner:TAG`.
images:
  - name: artemis-planner
    newName: artemis-planner
    newTag: latest
