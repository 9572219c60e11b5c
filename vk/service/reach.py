"""Fail fast when the Ray cluster or the MLflow tracking server cannot be reached.

Left alone, ``ray.init("host:6379")`` against a dead address retries for minutes and
``MlflowClient("http://...")`` retries with back-off for minutes too: a job would look hung.
These checks run before a job connects and raise :class:`Unreachable` naming the address,
where it came from, the reason and what to do, within ``VK_CONNECT_TIMEOUT_S`` seconds (5).
"""

from __future__ import annotations

import os
import socket
import urllib.error
import urllib.request
from urllib.parse import urlsplit

__all__ = ["Unreachable", "check_ray_address", "check_tracking_uri"]


class Unreachable(ConnectionError):
    """A service a job needs does not answer; the message says which, why, and what to do."""


def _timeout() -> float:
    raw = os.environ.get("VK_CONNECT_TIMEOUT_S", "5")
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"VK_CONNECT_TIMEOUT_S={raw!r}: not a number of seconds") from None
    if value <= 0:
        raise ValueError(f"VK_CONNECT_TIMEOUT_S={raw!r}: must be > 0")
    return value


def _split_host_port(address: str) -> tuple[str, int] | None:
    body = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = body.rstrip("/").rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]") or "127.0.0.1", int(port)


def check_ray_address(address: str, source: str = "--address") -> None:
    """Raise Unreachable unless the Ray GCS at ``address`` (``host:port`` or ``ray://host:port``) accepts a
    connection. ``auto`` and ``local`` are left to Ray (it answers those at once)."""
    if address in ("auto", "local"):
        return
    if address.startswith(("http://", "https://")):
        raise Unreachable(
            f"Ray address {address} ({source}) is a dashboard / job-submission URL; a job connects to the "
            "cluster's GCS address host:6379 (inside `ray job submit` it is set for you)"
        )
    hp = _split_host_port(address)
    if hp is None:
        raise ValueError(f"Ray address {address!r} ({source}): expected host:port, ray://host:port or auto")
    try:
        with socket.create_connection(hp, timeout=_timeout()):
            pass
    except OSError as exc:
        raise Unreachable(
            f"Ray cluster at {address} ({source}) is unreachable: {exc.strerror or exc}. Start one with "
            "`ray start --head`, or point --address / RAY_ADDRESS at a running head (host:6379)"
        ) from None


def check_tracking_uri(uri: str, source: str = "tracking URI") -> None:
    """Raise Unreachable unless the MLflow server at an ``http(s)://`` ``uri`` answers ``/health``;
    for an embedded ``sqlite:///`` store, unless its folder exists. Other schemes are left to MLflow."""
    scheme = urlsplit(uri).scheme
    if scheme in ("http", "https"):
        url = uri.rstrip("/") + "/health"
        try:
            with urllib.request.urlopen(url, timeout=_timeout()) as resp:
                if resp.status == 200:
                    return
                reason = f"HTTP {resp.status}"
        except urllib.error.HTTPError as exc:
            reason = f"HTTP {exc.code} {exc.reason}"
        except (urllib.error.URLError, OSError) as exc:
            reason = str(getattr(exc, "reason", exc))
        raise Unreachable(
            f"MLflow tracking server {uri} ({source}) is unreachable: {reason}. Start it (`mlflow server "
            "--host 127.0.0.1 --port 5000`), or set mlflow.tracking_uri / MLFLOW_TRACKING_URI / --tracking-uri "
            "to a running one (unset, vk uses the embedded sqlite:///mlflow.db)"
        )
    if scheme == "sqlite" and uri.startswith("sqlite:///"):
        folder = os.path.dirname(uri[len("sqlite:///") :]) or "."
        if not os.path.isdir(folder):
            raise Unreachable(f"MLflow tracking URI {uri} ({source}): folder {folder} does not exist")
