# Voluntary disruptions (node drains, cluster upgrades) take one planner pod at a time.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: artemis-planner
  labels:
    app.kubernetes.io/name: artemis-planner
spec:
  maxUnavailable: 1
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels:
      app.kubernetes.io/name: artemis-planner
