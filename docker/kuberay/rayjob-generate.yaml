# The VBOC dataset job (the paper's 201,000 problems) as a KubeRay RayJob: KubeRay creates a Ray cluster
# from rayClusterSpec, submits the entrypoint to it, and deletes the cluster when the job has finished.
# Needs the KubeRay operator >= 1.5.1 (authOptions), the image vk:latest pushed to a registry your nodes
# pull from (set `image:` below to it), and the PVC of docker/kuberay/pvc-data.yaml. See docker/README.md.
#   kubectl apply -f docker/kuberay/pvc-data.yaml
#   kubectl apply -f docker/kuberay/rayjob-generate.yaml
#   kubectl get rayjob vk-generate-paper
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: vk-generate-paper
  labels:
    app.kubernetes.io/name: vk
spec:
  # Runs on the head in the image's working directory /app (jobs/, experiments/ and vk/ are there).
  # --root: the PVC, explicitly; the dataset folder is /app/data/vboc/paper-<config hash>.
  entrypoint: python jobs/generate.py --config experiments/vboc/paper.yaml --root /app/data/vboc
  # Delete the Ray cluster ttlSecondsAfterFinished seconds after the job ends (succeeded or failed); the
  # dataset stays on the PVC. Re-applying the RayJob after a failure resumes: complete shards are skipped.
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 300
  rayClusterSpec:
    rayVersion: "2.61.0" # the Ray of the image (pyproject.toml's pin)
    # Token authentication: KubeRay generates the token into a Secret and sets RAY_AUTH_MODE=token and
    # RAY_AUTH_TOKEN on every Ray container and on the submitter.
    authOptions:
      mode: token
    headGroupSpec:
      rayStartParams:
        num-cpus: "0" # no tasks or actors on the head: it runs the GCS, the dashboard and the driver
        dashboard-host: "0.0.0.0"
      template:
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 1000 # vk, the image's user
            runAsGroup: 1000
            fsGroup: 1000 # the PVC writable by vk (on volume types that apply fsGroup)
          containers:
            - name: ray-head
              image: vk:latest # your registry's copy, e.g. registry.example.com/vk:latest
              imagePullPolicy: IfNotPresent
              workingDir: /app
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 10001
                  name: client
              env:
                - name: MLFLOW_TRACKING_URI
                  value: http://mlflow.mlflow.svc.cluster.local:5000 # your MLflow server
              resources:
                requests:
                  cpu: "2"
                  memory: 6Gi
                limits:
                  cpu: "2"
                  memory: 6Gi
              volumeMounts:
                - name: data
                  mountPath: /app/data
                - name: dshm
                  mountPath: /dev/shm
          volumes:
            - name: data
              persistentVolumeClaim:
                claimName: vk-data
            # Ray's object store lives in /dev/shm; a container's default is 64 MB.
            - name: dshm
              emptyDir:
                medium: Memory
                sizeLimit: 2Gi
    workerGroupSpecs:
      - groupName: cpu
        replicas: 4
        minReplicas: 1
        maxReplicas: 16
        # Each worker offers Ray its CPU limit (KubeRay sets --num-cpus from it): 4 x 4 = 16 VBOC solvers.
        rayStartParams: {}
        template:
          spec:
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
              runAsGroup: 1000
              fsGroup: 1000
            containers:
              - name: ray-worker
                image: vk:latest
                imagePullPolicy: IfNotPresent
                workingDir: /app
                env:
                  - name: MLFLOW_TRACKING_URI
                    value: http://mlflow.mlflow.svc.cluster.local:5000
                resources:
                  requests:
                    cpu: "4"
                    memory: 8Gi
                  limits:
                    cpu: "4"
                    memory: 8Gi
                volumeMounts:
                  - name: data
                    mountPath: /app/data
                  - name: dshm
                    mountPath: /dev/shm
            volumes:
              - name: data
                persistentVolumeClaim:
                  claimName: vk-data
              - name: dshm
                emptyDir:
                  medium: Memory
                  sizeLimit: 2Gi
