# MLflow tracking server image for docker/compose.yaml: MLflow (the same version as pyproject.toml's pin)
# and PostgreSQL's driver; nothing of vk. Runs as the non-root user mlflow (uid 1000).
#   docker build -f docker/mlflow.Dockerfile -t vk-mlflow:latest docker
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MLFLOW_DISABLE_TELEMETRY=true

RUN pip install mlflow==3.18.0 psycopg2-binary==2.9.13 \
    && useradd --create-home --uid 1000 --user-group --shell /usr/sbin/nologin mlflow \
    && mkdir -p /mlflow/artifacts \
    && chown -R mlflow:mlflow /mlflow

WORKDIR /mlflow
USER 1000:1000
EXPOSE 5000

HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=6 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:5000/health', timeout=4)"]

# compose passes the backend store (PostgreSQL) and the artifact destination; see docker/compose.yaml.
CMD ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000"]
