apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: artemis-bundles
  labels:
    app.kubernetes.io/name: artemis-planner
spec:
  # Every replica mounts it: a storage class that offers ReadOnlyMany (or ReadWriteMany).
  accessModes:
    - ReadOnlyMany
  resources:
    requests:
      storage: 1Gi
