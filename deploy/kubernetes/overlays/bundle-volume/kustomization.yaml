# Serve a bundle from a volume instead of the one baked into the image: a read-only
# PersistentVolumeClaim `artemis-bundles` holding bundle folders, and ARTEMIS_BUNDLE naming one
# of them. Copy a bundle onto the volume first (docs/deploy.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - pvc.yaml
patches:
  - path: bundle-volume.yaml
