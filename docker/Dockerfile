# vk image: the library, the CLI and the Ray / MLflow stack it runs on (CPU only).
#   docker build -f docker/Dockerfile -t vk .
#   docker run --rm -v "$PWD/results:/app/results" vk vk run
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MPLBACKEND=Agg MLFLOW_DISABLE_TELEMETRY=true \
    PIP_NO_CACHE_DIR=1
RUN apt-get update && apt-get install -y --no-install-recommends gcc g++ make curl \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app

# The CPU build of torch first, so the pinned torch==2.13.0 below does not pull CUDA wheels.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY vk ./vk
COPY jobs ./jobs
COPY experiments ./experiments
RUN pip install -e ".[dev]"

CMD ["vk", "--help"]
