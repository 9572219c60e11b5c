# A Ray cluster (one head, N workers) and an MLflow tracking server, the topology vk scales out on.
#   docker compose -f docker/compose.yaml up --build --scale ray-worker=2
#   Ray dashboard / job API: http://localhost:8265   MLflow UI: http://localhost:5000
#   docker compose -f docker/compose.yaml exec ray-head ray job submit --address http://127.0.0.1:8265 -- python jobs/run.py
name: vk
x-vk: &vk
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: vk:latest
  environment:
    MLFLOW_TRACKING_URI: http://mlflow:5000
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:-vk-local-token}
  volumes:
    - ../results:/app/results
    - ../data:/app/data

services:
  mlflow:
    <<: *vk
    command: >
      mlflow server --host 0.0.0.0 --port 5000
      --backend-store-uri sqlite:////mlflow/mlflow.db --artifacts-destination /mlflow/artifacts
      --allowed-hosts "mlflow:5000,localhost:5000,127.0.0.1:5000"
    environment:
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    volumes:
      - mlflow:/mlflow
    ports: ["5000:5000"]

  ray-head:
    <<: *vk
    command: ray start --head --dashboard-host 0.0.0.0 --port 6379 --num-cpus 2 --block
    ports: ["8265:8265"]
    shm_size: 2g
    depends_on: [mlflow]

  ray-worker:
    <<: *vk
    command: ray start --address ray-head:6379 --num-cpus 2 --block
    shm_size: 2g
    depends_on: [ray-head]

volumes:
  mlflow:
