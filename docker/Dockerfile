# vk image: the library, the CLI, the Ray job entrypoints and the Ray / MLflow client stack (CPU only).
# It runs the Ray head and the Ray workers of docker/compose.yaml and of docker/kuberay/.
#   docker build -f docker/Dockerfile -t vk:latest .
#   docker run --rm vk:latest vk run --out /tmp/flight
# No secret is baked in: the Ray token and the database password arrive at run time (compose secrets,
# Kubernetes Secrets). See docker/README.md.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    MLFLOW_DISABLE_TELEMETRY=true \
    RAY_USAGE_STATS_ENABLED=0 \
    VK_CACHE=/home/vk/.cache/vk

# gcc/g++ (and libc6-dev) stay in the image: the MPC and the VBOC solver compile generated C at run time
# (cached under $VK_CACHE). curl and wget: health checks (compose uses curl; KubeRay's default probes use
# wget). git: vk's code_version (dataset manifests, MLflow runs) reads the commit of a --working-dir upload.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc g++ libc6-dev curl wget git ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 1000 --user-group --shell /bin/bash vk

WORKDIR /app

# torch's CPU build first (its own index), so the pinned torch==2.13.0 of pyproject.toml is already met
# and no CUDA wheel is pulled.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

# Then exactly pyproject.toml's pins (ray[default,data]==2.61.0, mlflow==3.18.0, ...): the Ray in the image
# must be the Ray of the client that submits jobs. This layer is rebuilt only when pyproject.toml changes.
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

COPY vk ./vk
COPY jobs ./jobs
COPY experiments ./experiments
# vk itself (editable: /app/vk is the code the job entrypoints import), and the AVX2 HPIPM build for the
# MPC's QP in $VK_CACHE (vk setup hpipm; best-effort). The code stays root-owned and
# read-only to vk; /app itself, data/, results/ and the compile cache belong to vk. Named volumes mounted
# on /app/data and /app/results take this ownership when they are first created.
RUN pip install --no-deps -e . \
    && mkdir -p /app/data /app/results "$VK_CACHE" \
    && (vk setup hpipm || echo "warning: no AVX2 HPIPM build; the MPC's QP uses CasADi's generic one") \
    && chown vk:vk /app /app/data /app/results \
    && chown -R vk:vk /home/vk

# vk (uid 1000), numeric so that Kubernetes' runAsNonRoot can verify it.
USER 1000:1000

# 6379: Ray GCS, 8265: Ray dashboard and job API, 10001: Ray client.
EXPOSE 6379 8265 10001
CMD ["vk", "--help"]
