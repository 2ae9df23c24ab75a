# Node drains and cluster upgrades take the replicas down one at a time; the others keep answering.
# None for terrain-streams or zenoh-router: a single pod cannot stay up through its own eviction.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: terrain
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: replica
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: terrain-extension
      app.kubernetes.io/component: replica
