"""The lock files (requirements/*.lock, written by `make lock`) agree with pyproject.toml's
ranges and with each other, and the environment running the suite is the locked one."""

from __future__ import annotations

import importlib.metadata
import re
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement

tomllib = pytest.importorskip("tomllib", reason="reading pyproject.toml needs Python 3.11")

ROOT = Path(__file__).resolve().parents[1]
DEV_LOCK = ROOT / "requirements" / "dev.lock"
SERVE_LOCK = ROOT / "requirements" / "serve.lock"
PROJECTS = ("artemis-planner", "artemis-client")


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(lock: Path) -> dict[str, str]:
    found: dict[str, str] = {}
    for number, line in enumerate(lock.read_text().splitlines(), 1):
        if not line or line.startswith("#"):
            continue
        assert re.fullmatch(r"[A-Za-z0-9_.\-]+==[A-Za-z0-9_.+!\-]+", line), (
            f"{lock.name}:{number}: not a name==version pin: {line!r}"
        )
        name, version = line.split("==")
        assert normalise(name) not in found, f"{lock.name}: {name} pinned twice"
        found[normalise(name)] = version
    return found


def requirements(pyproject: Path, extras: tuple[str, ...]) -> list[Requirement]:
    """The project's direct requirements with these extras, its self-references expanded."""
    project = tomllib.loads(pyproject.read_text())["project"]
    own = normalise(project["name"])
    out = [Requirement(r) for r in project.get("dependencies", [])]
    todo, seen = list(extras), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for text in project["optional-dependencies"][extra]:
            requirement = Requirement(text)
            if normalise(requirement.name) == own:
                todo += sorted(requirement.extras)
            else:
                out.append(requirement)
    return out


def assert_satisfied(lock: Path, wanted: list[Requirement]) -> None:
    locked = pins(lock)
    missing = [str(r) for r in wanted if normalise(r.name) not in locked]
    assert not missing, f"{lock.name} lacks {missing}: run `make lock`"
    outside = [
        f"{r} (locked {locked[normalise(r.name)]})"
        for r in wanted
        if not r.specifier.contains(locked[normalise(r.name)].split("+")[0], prereleases=True)
    ]
    assert not outside, f"{lock.name} pins outside pyproject's ranges: {outside}: `make lock`"


def test_dev_lock_satisfies_every_range_it_installs() -> None:
    wanted = requirements(ROOT / "pyproject.toml", ("dev",))
    wanted += requirements(ROOT / "clients" / "python" / "pyproject.toml", ("plot",))
    assert_satisfied(DEV_LOCK, wanted)


def test_serve_lock_is_the_serve_extra_and_the_bare_sdk_at_dev_lock_versions() -> None:
    wanted = requirements(ROOT / "pyproject.toml", ("serve",))
    wanted += requirements(ROOT / "clients" / "python" / "pyproject.toml", ())
    assert_satisfied(SERVE_LOCK, wanted)
    serve, dev = pins(SERVE_LOCK), pins(DEV_LOCK)
    assert "torch" not in serve, "serving never installs torch"
    differ = {n: (v, dev.get(n)) for n, v in serve.items() if dev.get(n) != v}
    assert not differ, f"serve.lock and dev.lock disagree (serve, dev): {differ}"


def test_locks_name_no_project_package() -> None:
    for lock in (DEV_LOCK, SERVE_LOCK):
        assert not set(pins(lock)) & set(PROJECTS), f"{lock.name} pins the project itself"


def test_the_suite_runs_in_the_locked_environment() -> None:
    if Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        pytest.skip(f"not running from {ROOT / '.venv'} (make install), but {sys.prefix}")
    installed = {
        normalise(d.metadata["Name"]): d.version for d in importlib.metadata.distributions()
    }
    locked = pins(DEV_LOCK)
    differ = {n: (installed.get(n), v) for n, v in locked.items() if installed.get(n) != v}
    assert not differ, f".venv differs from dev.lock (installed, locked): {differ}: make install"
