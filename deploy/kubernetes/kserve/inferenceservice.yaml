# The model as a KServe InferenceService on the terrain-extension runtime (servingruntime.yaml), protocol v2:
#   curl -X POST http://<isvc host>/v2/models/pointr-terrain/infer -d @request.json
# storageUri pvc:// mounts the model store claim (../model-store-pvc.yaml, or your own) read-only at
# /mnt/models (Serverless mode: Knative's kubernetes.podspec-persistent-volume-claim feature must be on);
# the service still polls it, so new version folders are swapped in as with the plain Deployment.
# Scaling: Knative's concurrency (HTTP requests in flight per pod), the same signal and target as hpa.yaml.
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: pointr-terrain  # = the model folder: /v2/models/pointr-terrain/... on both sides
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
spec:
  predictor:
    minReplicas: 3
    maxReplicas: 50
    scaleMetric: concurrency
    scaleTarget: 3
    # > TERRAIN_DRAIN_S + TERRAIN_GRACEFUL_TIMEOUT_S (+ the queue-proxy's own drain): accepted requests finish
    terminationGracePeriodSeconds: 45
    automountServiceAccountToken: false
    securityContext:
      runAsNonRoot: true
      runAsUser: 10001
      seccompProfile:
        type: RuntimeDefault
    model:
      modelFormat:
        name: terrain-torchscript
        version: "1"
      runtime: terrain-extension
      protocolVersion: v2
      storageUri: pvc://terrain-model-store
