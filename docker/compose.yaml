# vk on one machine: PostgreSQL -> MLflow tracking server -> Ray head -> N Ray workers (docker/README.md).
#   secrets first (docker/README.md, "1. Secrets"), then from the repository root:
#   docker compose -f docker/compose.yaml up -d --build --scale ray-worker=2
#   docker compose -f docker/compose.yaml ps          # wait until every service is (healthy)
#   Ray dashboard + job API: http://127.0.0.1:8265 (token)   MLflow UI: http://127.0.0.1:5000
# Published ports bind to 127.0.0.1 unless VK_BIND says otherwise; PostgreSQL and the Ray GCS (6379)
# are reachable only on the compose network.
name: vk

x-ray: &ray
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: vk:latest
  init: true # tini as PID 1: reaps Ray's many child processes and forwards SIGTERM to `ray start`
  restart: unless-stopped
  # On SIGTERM `ray start` drains its node for up to 30 s before it stops its processes (an idle node
  # at once); Docker's default of 10 s would kill it mid-drain.
  stop_grace_period: 40s
  environment:
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN_PATH: /run/secrets/ray_auth_token # the token is the secret file, never an env value
    MLFLOW_TRACKING_URI: http://mlflow:5000
  secrets:
    - ray_auth_token
  # Ray keeps its object store in /dev/shm. Docker gives a container 64 MB of it, with which Ray moves
  # the store to /tmp (disk) and warns. 2 GB holds the 1 GB object store of the commands below plus the
  # shared memory torch and multiprocessing use; vk's objects are small (shards and episodes are files).
  shm_size: 2gb
  volumes:
    # One filesystem for every node: the workers write VBOC shards into the dataset folder and the
    # driver (on the head) reads them; the driver writes evaluations under /app/results.
    - data:/app/data
    - results:/app/results

services:
  postgres:
    image: postgres:17-alpine
    restart: unless-stopped
    environment:
      POSTGRES_USER: mlflow
      POSTGRES_DB: mlflow
      POSTGRES_PASSWORD_FILE: /run/secrets/postgres_password
    secrets:
      - postgres_password
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      # over TCP: the server of the first-start initialisation listens on the socket only
      test: ["CMD", "pg_isready", "-h", "127.0.0.1", "-U", "mlflow", "-d", "mlflow"]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 20s

  mlflow:
    build:
      context: ..
      dockerfile: docker/mlflow.Dockerfile
    image: vk-mlflow:latest
    restart: unless-stopped
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      MLFLOW_SERVER_ENABLE_JOB_EXECUTION: "false"
    secrets:
      - postgres_password
    # The backend store is postgresql+psycopg2://mlflow:<password>@postgres:5432/mlflow, the password read from the
    # secret file at start (URL-quoted). It goes in MLFLOW_BACKEND_STORE_URI, the environment variable of
    # --backend-store-uri, so that it never shows in a process list. --artifacts-destination: MLflow's
    # proxied artifacts (mlflow-artifacts:/), so every Ray node reads and writes them over HTTP through
    # this server (no shared bucket). --allowed-hosts: the Host headers accepted (DNS-rebinding guard).
    command:
      - sh
      - -c
      - |
        set -e
        pw=$$(python -c "import urllib.parse; print(urllib.parse.quote(open('/run/secrets/postgres_password').read().rstrip('\n'), safe=''))")
        export MLFLOW_BACKEND_STORE_URI="postgresql+psycopg2://mlflow:$${pw}@postgres:5432/mlflow"
        unset pw
        exec mlflow server --host 0.0.0.0 --port 5000 \
          --artifacts-destination /mlflow/artifacts \
          --allowed-hosts "${VK_MLFLOW_ALLOWED_HOSTS:-mlflow:5000,localhost:5000,127.0.0.1:5000}"
    volumes:
      - mlflow-artifacts:/mlflow/artifacts
    ports:
      - "${VK_BIND:-127.0.0.1}:5000:5000"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://localhost:5000/health', timeout=4)"
      interval: 10s
      timeout: 5s
      retries: 12
      start_period: 30s

  ray-head:
    <<: *ray
    depends_on:
      mlflow:
        condition: service_healthy
    # --num-cpus=0: no task or actor is scheduled on the head (Ray's advice for a head node); it runs the
    # GCS, the dashboard / job server and the job drivers, all work goes to the workers.
    command: >-
      ray start --head --num-cpus=0 --port=6379 --dashboard-host=0.0.0.0 --dashboard-port=8265
      --object-store-memory=1000000000 --block
    ports:
      - "${VK_BIND:-127.0.0.1}:8265:8265"
    healthcheck:
      # /api/gcs_healthz is one of the dashboard's public paths under token auth (no token needed here)
      # and answers only when the dashboard / job API is up and the GCS is alive.
      test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8265/api/gcs_healthz"]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 30s

  ray-worker:
    <<: *ray
    # No container_name and no ports: `--scale ray-worker=N` starts N of them.
    depends_on:
      ray-head:
        condition: service_healthy
    command: >-
      ray start --address=ray-head:6379 --num-cpus=${VK_WORKER_CPUS:-2}
      --object-store-memory=1000000000 --block
    healthcheck:
      # the raylet's health through this node's dashboard agent (a public path, as above)
      test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:52365/api/local_raylet_healthz"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 30s

secrets:
  # Created by you, git-ignored and never committed (docker/README.md, "1. Secrets").
  ray_auth_token:
    file: ./secrets/ray_auth_token
  postgres_password:
    file: ./secrets/postgres_password

volumes:
  pgdata:
  mlflow-artifacts:
  data:
  results:
