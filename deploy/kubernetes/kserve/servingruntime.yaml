# KServe custom serving runtime: this image speaks the Open Inference Protocol v2 (/v2/health/*,
# /v2/models/<name>/infer) natively, so KServe routes to it as it would to Triton. HTTP only: Zenoh is off
# (robots use the plain manifests in deploy/kubernetes/). KServe mounts the model (storageUri) at
# /mnt/models; there it must be a model store (<name>/<version>/...), and the InferenceService's name must
# be the model folder's (pointr-terrain). Settings: TERRAIN_* (service/config.py).
apiVersion: serving.kserve.io/v1alpha1
kind: ServingRuntime
metadata:
  name: terrain-extension
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
spec:
  supportedModelFormats:
    - name: terrain-torchscript  # TorchScript + manifest.json (terrain_spec.ModelManifest)
      version: "1"
      autoSelect: true
  protocolVersions: ["v2"]
  multiModel: false
  containers:
    - name: kserve-container
      image: terrain-extension:0.1.0
      imagePullPolicy: Always
      env:
        - name: TERRAIN_MODEL_STORE
          value: /mnt/models
        - name: TERRAIN_HTTP_PORT
          value: "8080"  # KServe's default container port
        - name: TERRAIN_ZENOH_ENABLED
          value: "false"
        - name: TERRAIN_GRACEFUL_TIMEOUT_S
          value: "30"
        - name: TERRAIN_DRAIN_S
          value: "1"
        - name: TERRAIN_TORCH_THREADS
          value: "1"
        - name: TERRAIN_TORCH_THREADS_IDLE
          value: "2"
      ports:
        - containerPort: 8080
          protocol: TCP
      resources:
        requests:
          cpu: "2"
          memory: 1Gi
        limits:
          cpu: "2"
          memory: 2Gi
      startupProbe:  # as in ../terrain.yaml
        httpGet:
          path: /v2/health/ready
          port: 8080
        periodSeconds: 2
        timeoutSeconds: 2
        failureThreshold: 30
      readinessProbe:
        httpGet:
          path: /v2/health/ready
          port: 8080
        periodSeconds: 10
        timeoutSeconds: 3
        failureThreshold: 3
      livenessProbe:
        httpGet:
          path: /v2/health/live
          port: 8080
        periodSeconds: 10
        timeoutSeconds: 3
        failureThreshold: 3
      securityContext:
        allowPrivilegeEscalation: false
        readOnlyRootFilesystem: true
        runAsNonRoot: true
        runAsUser: 10001
        capabilities:
          drop: ["ALL"]
