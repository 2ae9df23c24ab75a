# The fleet on Kubernetes (docs/deploy.md): a Zenoh router, HTTP + Zenoh-query replicas that scale on their
# in-flight requests, and the one consumer of the robot streams. Plain YAML, no templating:
#   kubectl apply -k deploy/kubernetes/
# Needs the Prometheus operator (ServiceMonitor) and the Prometheus adapter (prometheus-adapter/values.yaml)
# for the autoscaler's metric. The KServe variant is deploy/kubernetes/kserve/.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: terrain
labels:
  - pairs:
      app.kubernetes.io/part-of: terrain-extension
resources:
  - namespace.yaml
  - model-store-pvc.yaml
  - zenoh-router.yaml
  - terrain.yaml
  - streams.yaml
  - pdb.yaml
  - hpa.yaml
  - servicemonitor.yaml
  - networkpolicy.yaml
# Pin your registry's image here (kustomize's own image override): `kustomize edit set image
# terrain-extension=registry.example.com/terrain-extension@sha256:...`.
images:
  - name: terrain-extension
    newTag: "0.1.0"
