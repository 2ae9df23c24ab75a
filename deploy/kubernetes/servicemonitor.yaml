# Prometheus operator: scrape /metrics of the replicas and of the stream consumer (their Services carry
# app.kubernetes.io/name: terrain-extension). The autoscaler's metric comes from these scrapes.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: terrain
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: terrain-extension
  endpoints:
    - port: http
      path: /metrics
      interval: 15s
