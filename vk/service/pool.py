"""A pool of Ray actors that survives losing some of them (a killed worker, a lost node).

Every actor first answers ``describe()`` (its node id and whatever else it reports); only then
does it get work, ``per_actor`` items at a time.  When an actor dies, the items it held go back
to the front of the queue and whichever actor is up takes them, so the job goes on with the
nodes that are left; a replacement actor is started at once and joins when the cluster has
room for it.  An item whose actor died more than ``max_retries`` times comes back as lost.
Workers building their solvers is normal; only when no worker has been up for
``no_worker_warn_s`` (and three times the longest build a worker reported) does the pool warn
that the cluster may have no room for one.

Used by dataset generation (one shard per item) and evaluation (one episode per item);
:func:`ensure_ray` connects them (and the training sweep) to a cluster or starts a local Ray.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import ray

from vk.service.outputs import check_ray, ray_source

__all__ = ["WORKER_LOST", "ActorPool", "Outcome", "ensure_ray", "pool_size", "vk_env_options"]

# What Ray raises for work whose worker process or node went away (the work itself did not fail).
WORKER_LOST = (
    ray.exceptions.RayActorError,
    ray.exceptions.WorkerCrashedError,
    ray.exceptions.NodeDiedError,
    ray.exceptions.ObjectLostError,  # a result that lived in a lost node's object store
)


def ensure_ray(address: str | None = None, num_cpus: int | None = None) -> None:
    """Connect to ``address`` (or ``RAY_ADDRESS``; ``auto``: the cluster started on this machine),
    else start a fresh local Ray with ``num_cpus``; no-op when already connected."""
    if ray.is_initialized():
        return
    address, source = ray_source(address)
    if address:
        check_ray(address, source)  # well formed and answering: fail in seconds, not after Ray's minutes of retries
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)


def pool_size(requested: int | None, n_items: int) -> int:
    """Actors for ``n_items`` items: ``requested``, else every CPU the connected cluster has; at most one per item."""
    return max(1, min(requested or int(ray.available_resources().get("CPU", 1)), n_items))


def vk_env_options() -> dict:
    """Actor options that hand the driver's ``VK_*`` settings (e.g. VK_EXPERIMENTS) to the workers."""
    env = {k: v for k, v in os.environ.items() if k.startswith("VK_")}
    return {"runtime_env": {"env_vars": env}} if env else {}


def _kill(actor) -> None:
    try:
        ray.kill(actor)
    except Exception:  # already gone
        pass


@dataclass
class Outcome:
    item: Any
    result: Any = None
    node: str | None = None  # Ray node id of the actor that did the work
    lost: BaseException | None = None  # set when the item's actor died more than max_retries times


@dataclass(eq=False)  # compared by identity: a replaced slot is a new object
class _Slot:
    actor: Any
    info: dict | None = None  # describe() once up; None while starting
    load: int = 0


class ActorPool:
    """``make()`` creates an actor (with ``describe()``); ``call(actor, item)`` submits one item."""

    def __init__(
        self,
        make: Callable[[], Any],
        call: Callable[[Any, Any], Any],
        n_actors: int,
        per_actor: int = 1,
        max_retries: int = 2,
        key: Callable[[Any], Any] = lambda item: item,
        progress: Callable[[str], None] = print,
        no_worker_warn_s: float = 120.0,
        on_result: Callable[[Outcome], None] | None = None,
    ):
        """``no_worker_warn_s``: seconds with items waiting and no worker up before a warning (and
        between repeats); at least three times the longest ``build_seconds`` a worker's
        ``describe()`` reported, so that a replacement's normal build never warns.

        ``on_result(outcome)`` runs in the driver after the caller has taken each finished item (a
        test seam: a hook that raises there fails the driver mid-run, after the items it has seen)."""
        self.make, self.call, self.key, self.progress = make, call, key, progress
        self.on_result = on_result
        self.per_actor, self.max_retries, self.no_worker_warn_s = per_actor, max_retries, no_worker_warn_s
        self.slots = [_Slot(make()) for _ in range(n_actors)]
        self.described: list[dict] = []  # describe() of every actor that came up, replacements included
        self.deaths = 0
        self.start_failures = 0  # actors that died before describe() answered (e.g. their __init__ raised)

    def _warn_after(self) -> float:
        builds = [d["build_seconds"] for d in self.described if isinstance(d.get("build_seconds"), (int, float))]
        return max([self.no_worker_warn_s, *(3 * b for b in builds)])

    @property
    def nodes(self) -> list[str]:
        """The Ray nodes the actors that came up ran on, sorted."""
        return sorted({d["node"] for d in self.described})

    def run(self, items: list) -> Iterator[Outcome]:
        """Yields one Outcome per item, in completion order."""
        queue = list(items)
        retries: dict[Any, int] = {}
        tasks: dict[Any, tuple[int, _Slot, Any]] = {}  # ref -> (slot index, the slot it went to, item)
        probes: dict[Any, tuple[int, _Slot]] = {}  # describe() ref -> (slot index, slot)
        for i, slot in enumerate(self.slots):
            probes[slot.actor.describe.remote()] = (i, slot)

        def fill() -> None:
            for i, slot in enumerate(self.slots):
                while slot.info is not None and slot.load < self.per_actor and queue:
                    item = queue.pop(0)
                    tasks[self.call(slot.actor, item)] = (i, slot, item)
                    slot.load += 1

        def replace(i: int, dead: _Slot, exc: BaseException) -> None:
            if self.slots[i] is not dead:
                return  # already replaced (its other items report the same death)
            self.deaths += 1
            _kill(dead.actor)
            self.progress(
                f"a worker died (slot {i}, {type(exc).__name__}): its work goes back to the queue; replacement started"
            )
            self.slots[i] = _Slot(self.make())
            probes[self.slots[i].actor.describe.remote()] = (i, self.slots[i])

        idle_since, reports = time.monotonic(), 0  # since when items wait with no worker up (None: one is up)
        while queue or tasks:
            now = time.monotonic()
            if tasks:  # a worker is up (one that is up with nothing to do means the queue is empty)
                idle_since, timeout = None, None
            else:
                if idle_since is None:
                    idle_since, reports = now, 0
                timeout = max(0.0, idle_since + (reports + 1) * self._warn_after() - now)
            ready, _ = ray.wait([*tasks, *probes], num_returns=1, timeout=timeout)
            if not ready:
                reports += 1
                self.progress(
                    f"{len(queue)} item(s) wait for a worker: none has been up for "
                    f"{time.monotonic() - idle_since:.0f} s (does the cluster have a free CPU for one? "
                    "see `ray status`)"
                )
                continue
            ref = ready[0]
            if ref in probes:
                i, slot = probes.pop(ref)
                try:
                    info = ray.get(ref)
                except WORKER_LOST as exc:
                    self.start_failures += 1
                    if self.start_failures > max(3, 2 * len(self.slots)) and not self.described:
                        last = str(exc).strip().splitlines()[-1]  # the creation task's own error, not Ray's frame
                        raise RuntimeError(
                            f"no worker could start ({self.start_failures} tried); last: {last}"
                        ) from exc
                    replace(i, slot, exc)
                    continue
                if self.slots[i] is slot:
                    slot.info = info
                    self.described.append(info)
                fill()
                continue
            i, slot, item = tasks.pop(ref)
            slot.load -= 1
            try:
                result = ray.get(ref)
            except WORKER_LOST as exc:
                replace(i, slot, exc)
                k = self.key(item)
                retries[k] = retries.get(k, 0) + 1
                if retries[k] > self.max_retries:
                    yield Outcome(item, lost=exc)
                else:
                    queue.insert(0, item)
                fill()
                continue
            outcome = Outcome(item, result, slot.info["node"])
            yield outcome
            if self.on_result is not None:
                self.on_result(outcome)
            fill()

    def close(self) -> None:
        for slot in self.slots:
            _kill(slot.actor)
