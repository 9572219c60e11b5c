# The shared volume of docker/kuberay/rayjob-{generate,train,evaluate}.yaml, mounted at /app/data on the head
# and on every worker: the workers write VBOC shards into the dataset folder and the driver reads them, so it
# must be ReadWriteMany (NFS, CephFS, EFS, Filestore, Azure Files, ...). Holds the datasets (vboc/) and the
# evaluations (eval/). Created once and kept: deleting a RayJob (or its cluster) leaves the data here, and a
# resubmitted job resumes from it.
#   kubectl apply -f docker/kuberay/pvc-data.yaml
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: vk-data
  labels:
    app.kubernetes.io/name: vk
spec:
  accessModes:
    - ReadWriteMany
  # storageClassName: nfs-client   # a class of your cluster that provides ReadWriteMany
  resources:
    requests:
      storage: 20Gi # the paper dataset (201,000 problems) is well under 1 GiB; room for more
