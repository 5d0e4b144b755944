# Values for the prometheus-community/prometheus-adapter Helm chart: serves
# `artemis_concurrency` (requests planning or waiting in each pod: artemis_in_flight +
# artemis_queue_depth of the service's /metrics) on the custom metrics API, for the HPA of
# ../base/hpa.yaml. The same rule as configmap.yaml (a test holds them equal).
#   helm install prometheus-adapter prometheus-community/prometheus-adapter \
#     -n monitoring -f deploy/kubernetes/prometheus-adapter/values.yaml
prometheus:
  url: http://prometheus-server.monitoring.svc
  port: 80
rules:
  default: false
  custom:
    - seriesQuery: 'artemis_in_flight{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace:
            resource: namespace
          pod:
            resource: pod
      name:
        matches: ^artemis_in_flight$
        as: artemis_concurrency
      metricsQuery: >-
        sum(artemis_in_flight{<<.LabelMatchers>>} + artemis_queue_depth{<<.LabelMatchers>>})
        by (<<.GroupBy>>)
