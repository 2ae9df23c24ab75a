# Helm values for prometheus-community/prometheus-adapter: serves terrain_requests_in_flight per pod on the
# custom metrics API (custom.metrics.k8s.io), which hpa.yaml scales on. Not part of the kustomization
# (the adapter is cluster-wide):
#   helm install prometheus-adapter prometheus-community/prometheus-adapter -n monitoring \
#     -f deploy/kubernetes/prometheus-adapter/values.yaml
# Point prometheus.url at your Prometheus. The gauge is averaged over one minute, so one scrape (15 s)
# caught in a burst or a lull does not move the replica count.
prometheus:
  url: http://prometheus-operated.monitoring.svc
  port: 9090
rules:
  default: false
  custom:
    - seriesQuery: 'terrain_requests_in_flight{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: {resource: namespace}
          pod: {resource: pod}
      name:
        matches: "^terrain_requests_in_flight$"
        as: "terrain_requests_in_flight"
      metricsQuery: 'max(avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
