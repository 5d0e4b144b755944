"""One way to run independent tasks on several workers, for every job that has many: closed-loop
rollouts (``artemis sim``), scoring a split (``artemis eval``), the feature cache and generating
a split of the synthetic world.

Engines:

- ``local``: this process, in order;
- ``process``: a pool of worker processes on this machine (``spawn``: no state leaks in from
  the parent), each set up once by ``initializer(*initargs)``;
- ``ray``: Ray actors, each set up once the same way, on a local Ray started for the run or on
  the cluster at ``ray_address`` (Ray is the ``sim`` extra; the engine nuPlan and the NAVSIM
  devkit run their workers on).

``auto`` is ``local`` for one worker, ``ray`` when a Ray address is given, else ``process``.
A task function and its initializer must be importable module-level functions, as both pools
pickle them by name.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

ENGINES = ("auto", "local", "process", "ray")


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_engine(engine: str, workers: int, ray_address: str | None = None) -> str:
    """The engine ``auto`` stands for; refuses an unknown engine or a Ray that is missing."""
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: one of {ENGINES}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if engine == "auto":
        engine = "ray" if ray_address else ("process" if workers > 1 else "local")
    if engine == "ray" and not ray_available():
        raise ValueError("engine ray: Ray is not installed (pip install 'artemis-planner[sim]')")
    return engine


def _noop() -> None:
    return None


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int = 1,
    engine: str = "auto",
    ray_address: str | None = None,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    ordered: bool = True,
) -> Iterator[Any]:
    """``fn(task)`` for every task, on ``workers`` workers of ``engine``; results in task order
    (``ordered``) or as they finish."""
    engine = resolve_engine(engine, workers, ray_address)
    init = initializer or _noop
    if engine == "local" or not tasks:
        init(*initargs)
        yield from (fn(task) for task in tasks)
    elif engine == "process":
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, context, initializer=init, initargs=initargs) as pool:
            if ordered:
                yield from pool.map(fn, tasks, chunksize=1)
            else:
                futures = [pool.submit(fn, task) for task in tasks]
                yield from _as_completed(futures)
    else:
        yield from _on_ray(fn, tasks, workers, ray_address, init, initargs, ordered)


def _as_completed(futures: Iterable[Any]) -> Iterator[Any]:
    from concurrent.futures import as_completed

    for future in as_completed(list(futures)):
        yield future.result()


def _on_ray(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int,
    address: str | None,
    init: Callable[..., None],
    initargs: tuple,
    ordered: bool,
) -> Iterator[Any]:
    import ray
    from ray.util import ActorPool

    started = not ray.is_initialized()
    if started:
        options: dict[str, Any] = {"address": address}
        if not address:
            # A Ray of this run on this machine only: on loopback, and with this process's
            # import path, as a spawned process pool gets it.
            options = {
                "num_cpus": workers,
                "_node_ip_address": "127.0.0.1",
                "runtime_env": {"env_vars": {"PYTHONPATH": os.pathsep.join(sys.path)}},
            }
        ray.init(include_dashboard=False, log_to_driver=False, **options)
    try:

        @ray.remote(num_cpus=1)
        class Worker:
            def __init__(self) -> None:
                init(*initargs)

            def run(self, task: Any) -> Any:
                return fn(task)

        pool = ActorPool([Worker.remote() for _ in range(min(workers, len(tasks)))])
        mapping = pool.map if ordered else pool.map_unordered
        yield from mapping(lambda actor, task: actor.run.remote(task), tasks)
    finally:
        if started:
            ray.shutdown()
