# kubectl apply -k deploy/k8s   (or kubectl apply -f on each file). deploy/README.md says what to
# change for a cluster: the image, the host name, the datasets' volume.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - datasets-pvc.yaml
  - deployment.yaml
  - service.yaml
  - ingress.yaml
