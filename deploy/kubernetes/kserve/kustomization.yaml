# KServe variant (needs KServe and its CRDs installed): kubectl apply -k deploy/kubernetes/kserve/
# The model store claim comes from the plain manifests (kubectl apply -f ../namespace.yaml
# -f ../model-store-pvc.yaml) or is your own.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: terrain
resources:
  - servingruntime.yaml
  - inferenceservice.yaml
images:
  - name: terrain-extension
    newTag: "0.1.0"
