# The kernel training sweep of experiments/train/paper.yaml (four trials, one CPU each) on the paper dataset,
# as a KubeRay RayJob: KubeRay creates a Ray cluster from rayClusterSpec, submits the entrypoint to it, and
# deletes the cluster when the job has finished. The trials log to the MLflow server of MLFLOW_TRACKING_URI
# (it must serve artifacts: `mlflow server --artifacts-destination ...`), and the champion is registered
# there as models:/vk-kernel@champion. Needs what rayjob-generate.yaml needs (the KubeRay operator >= 1.5.1,
# the image in your registry, the PVC of pvc-data.yaml) and the dataset that job wrote. See docker/README.md.
#   kubectl apply -f docker/kuberay/rayjob-train.yaml
#   kubectl get rayjob vk-train-paper
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: vk-train-paper
  labels:
    app.kubernetes.io/name: vk
spec:
  # Runs on the head in the image's working directory /app (jobs/, experiments/ and vk/ are there).
  # --dataset: the folder rayjob-generate.yaml wrote on the PVC (/app/data/vboc/paper-<config hash>; its last
  # log line names it). The driver reads it on the head and hands the splits to the trials.
  entrypoint: python jobs/train.py --config experiments/train/paper.yaml --dataset /app/data/vboc/paper-bd0de89765c7
  # Delete the Ray cluster ttlSecondsAfterFinished seconds after the job ends (succeeded or failed); the runs
  # stay in MLflow. Re-applying the RayJob after a failure resumes: trials with a finished run are skipped.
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
        num-cpus: "0" # no trials on the head: it runs the GCS, the dashboard and the driver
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
        replicas: 1
        minReplicas: 1
        maxReplicas: 4
        # Each worker offers Ray its CPU limit (KubeRay sets --num-cpus from it): 1 x 4 = the sweep's four
        # trials at once (threads_per_trial: 1). More replicas only help a sweep with more trials.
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
