# The dataset stores (NAME.zarr folders written by `apbr convert`), shared read-only by every
# replica: a ReadOnlyMany volume (NFS, CephFS, a cloud file store). Replace with the cluster's
# storage class, or use a hostPath/NFS volume in deployment.yaml instead.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: apbr-datasets
  labels:
    app.kubernetes.io/name: apbr-server
spec:
  accessModes: ["ReadOnlyMany"]
  resources:
    requests:
      storage: 500Gi
