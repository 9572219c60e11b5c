"""The actor pool on a local Ray: a dead worker's items go to the workers left, nothing is lost or doubled."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from vk.service.pool import ActorPool


@pytest.fixture(scope="module")
def Doubler(ray_session):
    ray = ray_session

    @ray.remote(num_cpus=0)
    class Doubler:
        def describe(self) -> dict:
            return {"node": ray.get_runtime_context().get_node_id(), "pid": os.getpid()}

        def work(self, x: int, die_once: str | None, die_always: bool) -> tuple[int, int]:
            if die_always or (die_once and not Path(die_once).exists()):
                if die_once:
                    Path(die_once).touch()
                os._exit(1)
            return 2 * x, os.getpid()

    return Doubler


@pytest.fixture(scope="module")
def Builder(ray_session):
    """A worker that takes ``build_s`` to start (its solver build) and reports ``reported`` as its build time."""
    ray = ray_session

    @ray.remote(num_cpus=0)
    class Builder:
        def __init__(self, build_s: float, reported: float):
            time.sleep(build_s)
            self.reported = reported

        def describe(self) -> dict:
            return {"node": ray.get_runtime_context().get_node_id(), "build_seconds": self.reported}

        def work(self, x: int, die_once: str | None, die_always: bool) -> tuple[int, int]:
            if die_once and not Path(die_once).exists():
                Path(die_once).touch()
                os._exit(1)
            return 2 * x, os.getpid()

    return Builder


def call(die: dict, tmp: Path):
    def submit(actor, x):
        kind = die.get(x)
        return actor.work.remote(x, str(tmp / f"died-{x}") if kind == "once" else None, kind == "always")

    return submit


def test_every_item_once_when_a_worker_dies(Doubler, tmp_path):
    messages, made = [], []

    def make():
        made.append(Doubler.remote())
        return made[-1]

    pool = ActorPool(make, call({3: "once"}, tmp_path), 2, per_actor=2, progress=messages.append)
    try:
        out = list(pool.run(list(range(10))))
    finally:
        pool.close()
    assert sorted(o.item for o in out) == list(range(10))  # no gaps, no duplicates
    assert all(o.result[0] == 2 * o.item and o.lost is None for o in out)
    assert pool.deaths == 1 and any("a worker died" in m for m in messages)
    assert len(made) == 3  # two workers and the replacement (which may come up after the work is done)
    assert all(o.node == pool.described[0]["node"] for o in out)  # one node here


def test_work_goes_on_when_the_replacement_cannot_start(Doubler, tmp_path):
    """A lost node leaves no room for a replacement: the surviving worker takes the dead one's items."""
    made = []

    def make():
        made.append(1)
        # the third actor asks for a resource no node has: it never starts
        return (Doubler if len(made) <= 2 else Doubler.options(resources={"no-such-node": 1})).remote()

    pool = ActorPool(make, call({4: "once"}, tmp_path), 2, progress=lambda _: None)
    try:
        out = list(pool.run(list(range(8))))
    finally:
        pool.close()
    assert sorted(o.item for o in out) == list(range(8))
    assert len(made) == 3 and len(pool.described) == 2
    survivor = {o.result[1] for o in out if o.item > 4}
    assert len(survivor) == 1  # after the death, one worker did all the rest


def test_an_item_that_always_kills_its_worker_is_reported_lost(Doubler, tmp_path):
    pool = ActorPool(Doubler.remote, call({1: "always"}, tmp_path), 2, max_retries=2, progress=lambda _: None)
    try:
        out = {o.item: o for o in pool.run([0, 1, 2])}
    finally:
        pool.close()
    assert out[1].lost is not None and out[1].result is None
    assert out[0].result[0] == 0 and out[2].result[0] == 4
    assert pool.deaths == 3  # the first try and both retries


def fail_after(n: int):
    """An ``on_result`` hook: the driver fails once the caller has taken ``n`` items."""
    taken = []

    def hook(outcome) -> None:
        taken.append(outcome.item)
        if len(taken) == n:
            raise RuntimeError(f"injected driver failure after {n} items")

    return hook


def test_an_injected_driver_failure_stops_after_the_stored_items(Doubler, tmp_path):
    pool = ActorPool(Doubler.remote, call({}, tmp_path), 1, progress=lambda _: None, on_result=fail_after(2))
    seen = []
    with pytest.raises(RuntimeError, match="injected driver failure after 2 items"):
        for o in pool.run([5, 6, 7]):
            seen.append(o.item)
    pool.close()
    assert seen == [5, 6]


def test_workers_that_cannot_start_fail_the_run_with_their_error(ray_session, tmp_path):
    @ray_session.remote(num_cpus=0)
    class Broken:
        def __init__(self):
            raise ValueError("solver build failed")

        def describe(self) -> dict:
            return {}

    pool = ActorPool(Broken.remote, lambda actor, x: actor.describe.remote(), 2, progress=lambda _: None)
    with pytest.raises(RuntimeError, match=r"no worker could start .*solver build failed"):
        list(pool.run([1, 2, 3]))
    pool.close()


def waits(messages: list[str]) -> list[str]:
    return [m for m in messages if "wait for a worker" in m]


@pytest.mark.parametrize("warn_s", [30.0, 0.2])
def test_waiting_for_workers_that_build_warns_only_after_the_timeout(Builder, tmp_path, warn_s):
    messages = []
    pool = ActorPool(
        lambda: Builder.remote(1.5, 1.5), call({}, tmp_path), 2, progress=messages.append, no_worker_warn_s=warn_s
    )
    try:
        out = list(pool.run(list(range(4))))
    finally:
        pool.close()
    assert sorted(o.result[0] for o in out) == [0, 2, 4, 6]
    if warn_s > 10:  # a normal build: silent
        assert waits(messages) == []
    else:  # 1.5 s with none up is past a 0.2 s timeout
        assert waits(messages) and all("none has been up for" in m for m in waits(messages))


def test_the_wait_for_a_replacement_allows_for_the_build_time_workers_reported(Builder, tmp_path):
    """After a worker that reported a 5 s build dies, its replacement gets 15 s before a warning."""
    messages = []
    pool = ActorPool(
        lambda: Builder.remote(1.0, 5.0), call({0: "once"}, tmp_path), 1, progress=messages.append, no_worker_warn_s=0.2
    )
    try:
        out = list(pool.run([0, 1]))
    finally:
        pool.close()
    assert sorted(o.item for o in out) == [0, 1] and pool.deaths == 1
    died = next(i for i, m in enumerate(messages) if "a worker died" in m)
    assert waits(messages[:died])  # the first wait (nothing reported yet) is past 0.2 s
    assert waits(messages[died:]) == []  # the replacement's ~1 s build is within 3 x 5 s
