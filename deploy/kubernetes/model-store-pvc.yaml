# The model store: versioned folders <name>/<version>/{model.pt,manifest.json} (docs/service.md, "Model store
# and hot swap"). Every replica mounts it read-only and polls it (TERRAIN_POLL_INTERVAL_S), so a new version
# folder renamed into place on the volume is loaded and swapped in by all of them, no restart
# (docs/deploy.md, "Rolling out a new model version"). ReadWriteMany: a storage class that shares a
# volume between nodes (NFS, CephFS, a cloud file store).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: terrain-model-store
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
spec:
  accessModes: ["ReadWriteMany"]  # the replicas mount it read-only (readOnly: true), the publisher read-write
  resources:
    requests:
      storage: 1Gi  # a version is ~3 MB (model_store/pointr-terrain/*): room for hundreds
