"""Where kernels come from: the shipped kernel, a folder, an MLflow run, or the model registry.

A model reference is one of

- ``None`` or ``"shipped"``: the kernel committed with vk (``vk/kernels/alpha-ted6r``),
- ``"shipped-ipopt"``: the kernel shipped before it, trained on the IPOPT ``paper`` dataset
  (``vk/kernels/alpha-ted6r-ipopt``; the kernel of the measurements made before issue 25),
- a path to a kernel folder (``kernel.json`` + ``weights.safetensors``),
- ``runs:/<run_id>`` (the run's ``kernel`` artifact folder) or ``runs:/<run_id>/<path>``,
- ``models:/<name>@<alias>`` or ``models:/<name>/<version>`` (e.g. ``models:/vk-kernel@champion``).

Whatever the source, only JSON and safetensors are read: nothing is unpickled.  A lookup
(``runs:/``, ``models:/``) only reads a tracking store: against a local store that does not
exist (no ``mlflow.db`` yet) it fails without creating one.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

from vk.viability.kernel import Kernel

__all__ = [
    "SHIPPED",
    "SHIPPED_KERNELS",
    "ModelRefError",
    "experiment_id",
    "load_kernel",
    "local_store_path",
    "recorded_tracking_uri",
    "resolve_tracking_uri",
]

SHIPPED = Path(__file__).resolve().parents[1] / "kernels" / "alpha-ted6r"
SHIPPED_KERNELS = {"shipped": SHIPPED, "shipped-ipopt": SHIPPED.with_name("alpha-ted6r-ipopt")}
ARTIFACT = "kernel"  # the artifact folder of a training run that holds the kernel


class ModelRefError(ValueError):
    """A model reference cannot be resolved; the message says what was tried."""


def experiment_id(client, name: str, tracking_uri: str) -> str:
    """The id of MLflow experiment ``name``, created if missing (embedded store: artifacts beside the database)."""
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    location = None
    if tracking_uri.startswith("sqlite:"):
        location = (Path(tracking_uri[len("sqlite:///") :]).parent / "mlartifacts").as_uri()
    return client.create_experiment(name, artifact_location=location)


def resolve_tracking_uri(uri: str | None = None) -> str:
    """``uri``, else ``$MLFLOW_TRACKING_URI``, else the embedded ``sqlite:///<cwd>/mlflow.db``."""
    uri = uri or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
            uri = "sqlite:///" + str(Path(uri[len("sqlite:///") :]).resolve())  # workers have other cwds
        return uri
    return f"sqlite:///{Path.cwd().resolve() / 'mlflow.db'}"


def local_store_path(uri: str) -> Path | None:
    """The file or folder of a local tracking store (``sqlite:///<file>``, ``file:<folder>``, a bare path); None
    for a server (``http(s)://``, ``databricks``, a database server URL)."""
    if uri.startswith("sqlite:"):
        body = uri[len("sqlite:") :]
        return Path(body[3:]) if body.startswith("///") else None  # sqlite:// (no file) is in-memory
    if uri == "databricks" or uri.startswith("databricks"):  # MLflow's names of a Databricks workspace
        return None
    scheme = urlsplit(uri).scheme
    if scheme == "file":
        return Path(urlsplit(uri).path)
    if not scheme or len(scheme) == 1:  # a bare path (a one-letter scheme is a Windows drive)
        return Path(uri)
    return None


def recorded_tracking_uri(uri: str) -> str:
    """The tracking URI as recorded in a kernel's metadata: never a path of the machine that trained it.

    A local store is reduced to its file or folder name (``sqlite:////home/me/vk/mlflow.db`` ->
    ``sqlite:///mlflow.db``: "the mlflow.db beside the run"); a server URI is kept without any
    user name, password, query or fragment (``https://user:token@host/`` -> ``https://host/``).
    """
    local = local_store_path(uri)
    if local is not None:
        return f"sqlite:///{local.name}" if uri.startswith("sqlite:") else local.name
    parts = urlsplit(uri)
    host = parts.netloc.rpartition("@")[2]
    return urlunsplit((parts.scheme, host, parts.path, "", ""))


def load_kernel(ref: str | os.PathLike | None = None, tracking_uri: str | None = None) -> Kernel:
    """Load a kernel from any reference (see the module docstring)."""
    text = "shipped" if ref is None else str(ref)
    if text in SHIPPED_KERNELS:
        folder = SHIPPED_KERNELS[text]
        if not (folder / "kernel.json").is_file():
            raise ModelRefError(f"the {text} kernel is missing at {folder} (broken install?)")
        return Kernel.load(folder)
    if text.startswith(("runs:/", "models:/")):
        return _load_mlflow(text, resolve_tracking_uri(tracking_uri))
    path = Path(text)
    if path.is_dir():
        return Kernel.load(path)
    raise ModelRefError(
        f"model {text!r}: not a kernel folder, 'shipped', 'shipped-ipopt', runs:/<run_id> "
        "or models:/<name>@<alias> / models:/<name>/<version>"
    )


def _load_mlflow(ref: str, tracking_uri: str) -> Kernel:
    import mlflow
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from vk.service.reach import check_tracking_uri

    check_tracking_uri(tracking_uri, f"looking up {ref}")
    local = local_store_path(tracking_uri)
    if local is not None and not local.exists():  # MLflow would create an empty store just to find nothing
        raise ModelRefError(
            f"model {ref!r}: there is no MLflow store at {tracking_uri} (nothing trained or registered there); "
            "give the store with --tracking-uri or MLFLOW_TRACKING_URI"
        )
    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    try:
        if ref.startswith("runs:/"):
            run_id, _, sub = ref[len("runs:/") :].partition("/")
            run = client.get_run(run_id)
            source = f"{run.info.artifact_uri.rstrip('/')}/{sub or ARTIFACT}"
        else:
            body = ref[len("models:/") :]
            if "@" in body:
                name, alias = body.split("@", 1)
                version = client.get_model_version_by_alias(name, alias)
            else:
                name, _, number = body.partition("/")
                if not number.isdigit():
                    raise ModelRefError(f"model {ref!r}: expected models:/<name>@<alias> or models:/<name>/<version>")
                version = client.get_model_version(name, number)
            source = version.source
        with tempfile.TemporaryDirectory(prefix="vk-kernel-") as tmp:
            local = mlflow.artifacts.download_artifacts(artifact_uri=source, dst_path=tmp, tracking_uri=tracking_uri)
            return Kernel.load(local)
    except MlflowException as exc:
        raise ModelRefError(f"model {ref!r} at tracking URI {tracking_uri}: {exc.message}") from None
