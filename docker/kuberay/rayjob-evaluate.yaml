# The evaluation of experiments/eval/default.yaml (200 layouts x 3 variants = 600 closed-loop episodes) with
# the registered champion, as a KubeRay RayJob: KubeRay creates a Ray cluster from rayClusterSpec, submits the
# entrypoint to it, and deletes the cluster when the job has finished. The model is fetched from the MLflow
# server of MLFLOW_TRACKING_URI (registered there by rayjob-train.yaml), the evaluation logged there as a run
# of experiment vk-eval, and its files (episodes.parquet, steps/, summary.json, report.md, report.html)
# written to the PVC. Needs what rayjob-generate.yaml needs (KubeRay operator >= 1.5.1, the image in your
# registry, the PVC of pvc-data.yaml). See docker/README.md.
#   kubectl apply -f docker/kuberay/rayjob-evaluate.yaml
#   kubectl get rayjob vk-evaluate-paper
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: vk-evaluate-paper
  labels:
    app.kubernetes.io/name: vk
spec:
  # Runs on the head in the image's working directory /app (jobs/, experiments/ and vk/ are there).
  # --out: a folder on the PVC, explicitly (the driver writes the episodes there as they finish). A later
  # champion is another model under the same reference: evaluate it into a new --out.
  entrypoint: python jobs/evaluate.py --config experiments/eval/default.yaml --model models:/vk-kernel@champion --out /app/data/eval/default-champion
  # Delete the Ray cluster ttlSecondsAfterFinished seconds after the job ends (succeeded or failed); the
  # results stay on the PVC. Re-applying the RayJob after a failure resumes: finished episodes are skipped.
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
        num-cpus: "0" # no episodes on the head: it runs the GCS, the dashboard and the driver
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
        # Each worker offers Ray its CPU limit (KubeRay sets --num-cpus from it): 4 x 4 = 16 episodes at once.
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
