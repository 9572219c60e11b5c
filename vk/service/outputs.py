"""What a command checks before it writes anything: its output path and the services it will talk to.

**Outputs are never clobbered.**  :func:`check_output` refuses an output folder that is a file or holds
anything, unless it holds a run the command resumes (its ``resume_marker`` file is there: the command's
own service then checks that the run is this same one, before it writes); an output file that exists is
refused.  Either is a :class:`FileExistsError` (the CLI's exit code 1) and nothing is written.

**Service addresses.**  A Ray address must be ``host:port``, ``ray://host:port``, ``auto`` or ``local``
and an MLflow tracking URI one of the forms MLflow serves (:data:`TRACKING_FORMS`); anything else is a
:class:`MalformedAddress` (exit code 2).  :func:`check_ray` and :func:`check_tracking` then try the
service (:mod:`vk.service.reach`, a TCP connect or ``/health`` within ``VK_CONNECT_TIMEOUT_S``): one
that does not answer is :class:`vk.service.reach.Unreachable` (exit code 3).  Nothing here imports Ray
or MLflow.
"""

from __future__ import annotations

import os
import re
import socket
from pathlib import Path
from urllib.parse import urlsplit

from vk.service.reach import Unreachable, _timeout, check_ray_address, check_tracking_uri

__all__ = [
    "RAY_FORMS",
    "TRACKING_FORMS",
    "MalformedAddress",
    "check_output",
    "check_ray",
    "check_tracking",
    "ray_address_form",
    "ray_source",
    "tracking_uri_form",
]

#: the Ray addresses a job connects with
RAY_FORMS = "host:port (the cluster's GCS, e.g. 127.0.0.1:6379), ray://host:port, auto or local"
#: the MLflow tracking URIs vk accepts
TRACKING_FORMS = (
    "sqlite:///PATH (a database file), http(s)://HOST[:PORT] (a tracking server), "
    "postgresql://, mysql:// or mssql://[USER@]HOST[:PORT]/DB, databricks[://PROFILE], or a folder / "
    "file:PATH (MLflow's file store, only with MLFLOW_ALLOW_FILE_STORE=true)"
)

_HOST = r"(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_][A-Za-z0-9_.-]*)"
_RAY = re.compile(rf"^(?:ray://)?({_HOST}):([0-9]{{1,5}})/?$")
_DATABASES = {"postgresql": 5432, "mysql": 3306, "mssql": 1433}


class MalformedAddress(ValueError):
    """A Ray address or tracking URI that is not of a form the service takes (the CLI's exit code 2)."""


def _listing(folder: Path, limit: int = 3) -> str:
    names = sorted(p.name for p in folder.iterdir())
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _json_or_none(path: Path):
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None


def check_output(
    path: str | os.PathLike,
    option: str = "--out",
    kind: str = "folder",
    resume_marker: str | None = None,
    what: str = "run",
) -> None:
    """Refuse ``path`` as the output of a command (:class:`FileExistsError`, nothing written).

    ``kind="file"``: refused when it exists.  ``kind="folder"``: refused when it is a file, or a folder that
    holds anything and not ``resume_marker`` (the file a resumable run leaves first, e.g. an evaluation's
    ``config.json``; None: the command never resumes, any content is refused).  ``what``: the run, in the
    message.
    """
    path = Path(path)
    if kind == "file":
        if path.exists() or path.is_symlink():
            raise FileExistsError(f"{option} {path}: exists (never overwritten); choose another path")
        return
    if not path.exists():
        return
    if not path.is_dir():
        raise FileExistsError(f"{option} {path}: is a file, not a folder (never overwritten); choose another path")
    if not any(path.iterdir()):
        return
    marker = path / resume_marker if resume_marker is not None else None
    if marker is not None and marker.is_file():
        if marker.suffix == ".json" and not isinstance(_json_or_none(marker), dict):
            raise FileExistsError(f"{option} {path}: its {resume_marker} is damaged (not a JSON object), so it "
                                  f"holds no {what} to resume; never written into: choose a new or empty "
                                  "folder")  # fmt: skip
        return  # the service compares the run it holds with this one before it writes
    held = f"holds {_listing(path)}"
    if resume_marker is None:
        raise FileExistsError(f"{option} {path}: is not empty ({held}); a {what} is never written into a folder "
                              "that holds anything: choose a new or empty folder")  # fmt: skip
    raise FileExistsError(f"{option} {path}: is not empty and holds no {what} ({held}; no {resume_marker}); never "
                          f"written into: choose a new or empty folder, or the folder of this same {what} to "
                          "resume it")  # fmt: skip


# --- Ray ------------------------------------------------------------------------------------------


def ray_source(address: str | None) -> tuple[str | None, str]:
    """The Ray address a job will use (``address``, else ``RAY_ADDRESS``, else None: a new local Ray) and where
    it came from (``--address`` or ``RAY_ADDRESS``)."""
    if address:
        return address, "--address"
    env = os.environ.get("RAY_ADDRESS")
    return (env, "RAY_ADDRESS") if env else (None, "--address")


def ray_address_form(address: str, source: str = "--address") -> None:
    """:class:`MalformedAddress` unless ``address`` is one of :data:`RAY_FORMS` (port 1..65535)."""
    text = address.strip()
    if text in ("auto", "local"):
        return
    if text.startswith(("http://", "https://")):
        raise MalformedAddress(
            f"{source} {address}: a dashboard / job-submission URL, not a Ray address; a job connects to the "
            f"cluster's GCS address host:6379 (inside `ray job submit` it is set for you); expected {RAY_FORMS}"
        )
    m = _RAY.match(text)
    if m is None or not 0 < int(m.group(2)) < 65536:
        raise MalformedAddress(f"{source} {address!r}: not a Ray address; expected {RAY_FORMS}")


def check_ray(address: str | None, source: str | None = None) -> None:
    """The Ray address a job will use (``address``, else ``RAY_ADDRESS``) is well formed
    (:class:`MalformedAddress`) and its GCS accepts a connection (:class:`Unreachable`); no address: a new
    local Ray, nothing to check."""
    address, found = ray_source(address)
    if address is None:
        return
    source = source or found
    ray_address_form(address, source)
    check_ray_address(address.strip(), source)


# --- MLflow ---------------------------------------------------------------------------------------


def _file_store(uri: str, source: str) -> None:
    if os.environ.get("MLFLOW_ALLOW_FILE_STORE", "").strip().lower() in ("true", "1"):
        return
    name = Path(urlsplit(uri).path if uri.startswith("file:") else uri).name or "mlflow"
    raise MalformedAddress(
        f"{source} {uri!r}: a folder or file: URI is MLflow's file store, which this MLflow refuses (set "
        f"MLFLOW_ALLOW_FILE_STORE=true to use one); for a local store give sqlite:///{name}.db; expected "
        f"{TRACKING_FORMS}"
    )


def tracking_uri_form(uri: str, source: str = "--tracking-uri") -> None:
    """:class:`MalformedAddress` unless ``uri`` is one of :data:`TRACKING_FORMS`."""
    bad = f"{source} {uri!r}: not an MLflow tracking URI"
    if not uri or uri != uri.strip():
        raise MalformedAddress(f"{bad} (empty, or with surrounding spaces); expected {TRACKING_FORMS}")
    if uri in ("databricks", "databricks-uc", "uc"):  # MLflow's names of a Databricks workspace
        return
    parts = urlsplit(uri)
    scheme = parts.scheme.lower()
    base = scheme.split("+", 1)[0]  # postgresql+psycopg2://...
    if not scheme or len(scheme) == 1:  # a bare path (a one-letter scheme is a Windows drive)
        _file_store(uri, source)
    elif scheme == "file":
        _file_store(uri, source)
    elif scheme == "sqlite":
        if not uri.startswith("sqlite:///") or not uri[len("sqlite:///") :].strip("/"):
            raise MalformedAddress(f"{bad}: a sqlite store is sqlite:///PATH (three slashes, then the file); "
                                   f"expected {TRACKING_FORMS}")  # fmt: skip
    elif scheme in ("http", "https"):
        try:
            port = parts.port
        except ValueError:
            port = -1
        if not parts.hostname or port == -1 or port == 0:
            raise MalformedAddress(f"{bad}: {scheme}:// needs a host (and a port 1..65535 when given), e.g. "
                                   f"http://127.0.0.1:5000; expected {TRACKING_FORMS}")  # fmt: skip
    elif base in _DATABASES:
        try:
            port = parts.port
        except ValueError:
            port = -1
        if not uri.lower().startswith(f"{scheme}://") or not parts.hostname or port == -1 or port == 0:
            raise MalformedAddress(f"{bad}: a {base} store is {base}://[USER[:PASSWORD]@]HOST[:PORT]/DATABASE; "
                                   f"expected {TRACKING_FORMS}")  # fmt: skip
    elif scheme in ("databricks", "databricks-uc", "uc"):
        return
    else:
        raise MalformedAddress(f"{bad}: unknown scheme {parts.scheme!r}; expected {TRACKING_FORMS}")


def check_tracking(uri: str | None, source: str = "--tracking-uri") -> str:
    """The tracking URI a job will use (``uri``, else ``MLFLOW_TRACKING_URI``, else the embedded
    ``sqlite:///mlflow.db``), once it is well formed (:class:`MalformedAddress`) and its server answers
    (:class:`Unreachable`: an http(s) server's ``/health``, a database server's port, a sqlite file's
    folder); returns it resolved."""
    from vk.service.models import resolve_tracking_uri

    if not uri:
        source = "MLFLOW_TRACKING_URI" if os.environ.get("MLFLOW_TRACKING_URI") else "the embedded default"
    resolved = resolve_tracking_uri(uri)
    tracking_uri_form(resolved, source)
    check_tracking_uri(resolved, source)
    parts = urlsplit(resolved)
    base = parts.scheme.lower().split("+", 1)[0]
    if base in _DATABASES and parts.hostname:
        port = parts.port or _DATABASES[base]
        try:
            with socket.create_connection((parts.hostname, port), timeout=_timeout()):
                pass
        except OSError as exc:
            raise Unreachable(
                f"MLflow tracking database {parts.hostname}:{port} ({source}) is unreachable: {exc.strerror or exc}; "
                "start it, or point --tracking-uri / MLFLOW_TRACKING_URI at a running one"
            ) from None
    return resolved
