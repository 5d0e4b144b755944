# Scales on the requests in each pod, planning or waiting (artemis_in_flight +
# artemis_queue_depth of /metrics), as KServe scales on concurrency. The Prometheus adapter
# serves it as the custom metric `artemis_concurrency` (../prometheus-adapter). The target is
# one request per planning run (ARTEMIS_WORKERS): above it requests queue and latency grows.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: artemis-planner
  labels:
    app.kubernetes.io/name: artemis-planner
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: artemis-planner
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: artemis_concurrency
        target:
          type: AverageValue
          averageValue: "1"
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
