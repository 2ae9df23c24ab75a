# Scales the replicas on terrain_requests_in_flight (service/metrics.py: admitted requests being read,
# preprocessed, queued or run), averaged over the pods, as the Prometheus adapter serves it
# (prometheus-adapter/values.yaml). A replica gives its most scans/s at 4 requests in flight
# (bench/results/service.json: 4 clients); at 8 its latency doubles for fewer scans/s. The target of 3 adds
# pods before one saturates. CPU would be a poor signal: torch keeps the cores busy at any load.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: terrain
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: replica
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: terrain
  minReplicas: 3
  maxReplicas: 50  # 100 robots at 10 Hz need 46 (docs/deploy.md, "Capacity"); raise it for a larger fleet
  metrics:
    - type: Pods
      pods:
        metric:
          name: terrain_requests_in_flight
        target:
          type: AverageValue
          averageValue: "3"
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Percent
          value: 100  # at most double per minute: a new pod needs its start-up time before it helps
          periodSeconds: 60
    scaleDown:
      stabilizationWindowSeconds: 300  # a lull of a few minutes does not shed pods that will be needed again
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
