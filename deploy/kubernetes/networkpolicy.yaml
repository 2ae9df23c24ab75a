# Only the ports the pods serve are reachable: HTTP (clients, Prometheus) on the service pods, Zenoh on the
# router. Narrow `from` to your namespaces / ingress controller where the cluster allows.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: terrain
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: terrain-extension
  policyTypes: ["Ingress"]
  ingress:
    - ports:
        - port: http
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: zenoh-router
  namespace: terrain
  labels:
    app.kubernetes.io/name: zenoh-router
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: zenoh-router
  policyTypes: ["Ingress"]
  ingress:
    - ports:
        - port: zenoh
          protocol: TCP
