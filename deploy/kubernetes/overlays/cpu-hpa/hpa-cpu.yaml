# `metrics` is replaced as a whole (an atomic list). With one planning run per pod
# (ARTEMIS_WORKERS=1) a pod seldom keeps more than one of its 2 CPUs busy: warm-up keeps 1
# intra-op thread for the graph groups that gain nothing from 2 (artemis_intra_op_threads), so
# utilisation of the request levels off near 50 % and 40 % is close to busy (docs/deploy.md).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: artemis-planner
spec:
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 40
