# The prometheus-adapter configuration (its --config file) for an adapter installed without
# the Helm chart: the rule of values.yaml. Mount it as the adapter's config.yaml; merge the
# rule into your own config where the adapter already serves other metrics.
apiVersion: v1
kind: ConfigMap
metadata:
  name: adapter-config
  namespace: monitoring
  labels:
    app.kubernetes.io/name: prometheus-adapter
data:
  config.yaml: |
    rules:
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
