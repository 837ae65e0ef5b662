"""``executor: ray``: a stage's units run on a pool of Ray actors.

Each actor runs ``setup()`` once (a detector's weights, a voxel map) and then one unit after
another; every worker writes its shards straight into the workdir through the store (tmp file,
fsync, rename), so the workdir must be a path every node sees. The driver only hands out units,
records each finished one in the stage's progress file and, after the last, writes the manifest:
a killed driver resumes from the recorded units, exactly as under the local executor.

A worker that dies (process killed, node lost) is restarted by Ray and its unit retried
(``max_retries``); a unit that fails for good stops the hand-out, the units already running
finish and are kept, and the stage fails naming the unit.

``address: null`` starts a private instance whose every server listens on 127.0.0.1 only. Ray
resolves a loopback node address to the machine's network address unless it runs in
single-machine mode, which is what ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` selects (Ray's own
switch, read when ``ray`` is imported); the address is checked after start.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from curator.pipeline.executor import ExecutorError, RaySettings, UnitError, UnitSpec, UnitWork, run_unit

LOOPBACK = "127.0.0.1"
SINGLE_MACHINE_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
UNITS_IN_FLIGHT_PER_WORKER = 2  # one running, one queued: the worker never waits for the driver
log = logging.getLogger("curator")


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExecutorError(
            "settings.executor 'ray' needs Ray, an optional extra: pip install -e '.[ray]' "
            "(or set executor: local)"
        ) from None
    return ray


_connected_to: list[str | None] = []  # the address this process connected with (one cluster per run)


def connect(settings: RaySettings) -> Any:
    """The ``ray`` module, connected as ``settings`` say (an existing connection is reused; a
    stage that asks for another cluster than the one this process joined is refused)."""
    if settings.address is None:
        os.environ[SINGLE_MACHINE_ENV] = "0"  # before the first import of ray: servers bind to loopback
    ray = import_ray()
    if ray.is_initialized():
        if _connected_to and _connected_to[0] != settings.address:
            raise ExecutorError(
                f"settings.ray.address {settings.address!r} differs from the cluster this run already uses "
                f"({_connected_to[0]!r}); one run talks to one Ray cluster: give every stage the same address"
            )
        return ray
    common = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    if settings.address is None:
        ray.init(address="local", num_cpus=settings.num_cpus, _node_ip_address=LOOPBACK, **common)
        node_ip = ray.util.get_node_ip_address()
        if node_ip != LOOPBACK:
            ray.shutdown()
            raise ExecutorError(
                f"the private Ray instance took node address {node_ip}, not {LOOPBACK} (ray was imported before "
                f"curator could set {SINGLE_MACHINE_ENV}=0); set that variable before starting Python"
            )
        _connected_to[:] = [None]
        return ray
    try:
        ray.init(address=settings.address, **common)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ExecutorError(
            f"cannot reach the Ray cluster at settings.ray.address {settings.address!r}: {e}. Start one with "
            "`ray start --head` (then address: auto) or use address: null for a private instance on this machine"
        ) from e
    _connected_to[:] = [settings.address]
    return ray


class UnitWorker:
    """A Ray actor: builds its state once, then runs units (curator.pipeline.executor.run_unit)."""

    def __init__(self, setup: Callable[[], Any] | None, threads: int):
        import torch

        torch.set_num_threads(threads)  # its reserved CPUs (the driver's OMP_NUM_THREADS may have been inherited)
        self.state = setup() if setup is not None else None

    def run(self, spec: UnitSpec, work: UnitWork, payload: Any) -> tuple[dict, Any]:
        return run_unit(spec, work, self.state, payload)


def pool_size(cluster: dict[str, float], settings: RaySettings, pending: int) -> int:
    """Workers to start: ``settings.workers`` or what the cluster's CPUs (and GPUs) hold, at most one per unit."""
    if settings.workers is not None:
        n = settings.workers
    else:
        n = int(cluster.get("CPU", 1) // settings.num_cpus_per_task)
        if settings.num_gpus_per_task > 0:
            n = min(n, int(cluster.get("GPU", 0) // settings.num_gpus_per_task))
    return max(1, min(n, pending))


def _cause(error: BaseException) -> str:
    """The worker's error in one line (Ray wraps it with a long remote traceback)."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    first = str(error).strip().splitlines()
    return f"{type(error).__name__}: {first[0] if first else ''}"


def run_ray(specs: Sequence[UnitSpec], work: UnitWork, payloads: dict[str, Any], setup: Callable[[], Any] | None,
            settings: RaySettings) -> Iterator[tuple[str, dict, Any]]:
    """Run ``specs`` on a pool of actors; yield (unit, shard records, result) as each finishes.

    Raises UnitError for the first unit that failed for good, after the units already running
    have finished (and been yielded, so the caller records them).
    """
    if not specs:
        return
    ray = connect(settings)
    n = pool_size(ray.cluster_resources(), settings, len(specs))
    actor_class = ray.remote(UnitWorker).options(
        num_cpus=settings.num_cpus_per_task, num_gpus=settings.num_gpus_per_task,
        max_restarts=settings.max_retries, max_task_retries=settings.max_retries,
    )
    threads = max(1, int(settings.num_cpus_per_task))
    actors = [actor_class.remote(setup, threads) for _ in range(n)]
    todo = deque(specs)
    in_flight: dict[Any, tuple[UnitSpec, Any]] = {}

    def hand_out(actor: Any) -> None:
        spec = todo.popleft()
        ref = actor.run.options(retry_exceptions=settings.retry_exceptions).remote(spec, work, payloads[spec.unit])
        in_flight[ref] = (spec, actor)

    failure: UnitError | None = None
    try:
        for _ in range(UNITS_IN_FLIGHT_PER_WORKER):
            for actor in actors:
                if todo:
                    hand_out(actor)
        while in_flight:
            (ref,), _ = ray.wait(list(in_flight), num_returns=1)
            spec, actor = in_flight.pop(ref)
            try:
                shards, result = ray.get(ref)
            except Exception as e:  # noqa: BLE001 - a task error of any kind fails this unit
                if failure is None:
                    failure = UnitError(spec.unit, _cause(e))
                    todo.clear()  # hand out nothing more; let the running units finish
                continue
            yield spec.unit, shards, result
            if todo:
                hand_out(actor)
    finally:
        for actor in actors:
            ray.kill(actor)
    if failure is not None:
        raise failure
