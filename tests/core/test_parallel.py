"""The one runner of many independent tasks (core/parallel.py): every engine gives the same
results, each worker is set up once, and bad settings are refused."""

from __future__ import annotations

import os

import pytest

from artemis.core.parallel import resolve_engine, run_tasks

_STATE: dict[str, int] = {}


def _setup(offset: int) -> None:
    _STATE["offset"] = offset
    _STATE["setups"] = _STATE.get("setups", 0) + 1


def _work(task: int) -> tuple[int, int, int]:
    return task * task + _STATE["offset"], os.getpid(), _STATE["setups"]


@pytest.mark.parametrize("engine", ["local", "process", "ray"])
def test_every_engine_gives_the_same_results(engine: str) -> None:
    if engine == "ray":
        pytest.importorskip("ray", reason="Ray is the sim extra")
    tasks = list(range(6))
    workers = 1 if engine == "local" else 2
    out = list(run_tasks(_work, tasks, workers, engine, None, _setup, (10,)))
    assert [value for value, _, _ in out] == [t * t + 10 for t in tasks]  # task order
    assert all(setups == 1 for _, _, setups in out)  # each worker set up once
    if engine != "local":
        assert os.getpid() not in {pid for _, pid, _ in out}
        assert len({pid for _, pid, _ in out}) <= workers
    unordered = run_tasks(_work, tasks, workers, engine, None, _setup, (0,), ordered=False)
    assert sorted(value for value, _, _ in unordered) == [t * t for t in tasks]


def test_auto_and_bad_settings() -> None:
    assert resolve_engine("auto", 1) == "local"
    assert resolve_engine("auto", 3) == "process"
    with pytest.raises(ValueError, match="engine"):
        resolve_engine("threads", 2)
    with pytest.raises(ValueError, match="workers"):
        resolve_engine("process", 0)
