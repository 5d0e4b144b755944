"""The mistakes a new user makes in the first ten minutes, each answered by a message that names
what is wrong and what to do, with an ordinary exit code: never a signal, never a traceback.

Every command runs for real in a subprocess (the installed ``artemis`` and ``artemis-client``
entry points), against a real port, a real generated split and a real rollout.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
DEMO = ROOT / "bundles" / "artemis-demo"
NOTHING_LISTENS = "http://127.0.0.1:9"  # the discard port: connection refused on a test host


def invoke(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``argv[0]`` of this environment's entry points, run from the repository root."""
    return subprocess.run(
        [str(BIN / argv[0]), *argv[1:]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, **(env or {})},
    )


def run(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """A command that must be refused: an ordinary error code, no traceback, no abort."""
    result = invoke(*argv, env=env)
    assert result.returncode in (1, 2), (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr and "terminate called" not in result.stderr, (
        result.stderr
    )
    return result


@pytest.fixture(scope="module")
def small_split(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A labelled 2-log split without sensors (the scenario catalogue needs only the logs)."""
    from small_world import tiny_config

    from artemis.world.synthetic.generate import generate_split

    root = tmp_path_factory.mktemp("two-logs")
    list(generate_split(root, "two", 2, 11, tiny_config(), sensors=False))
    return root


def test_a_port_in_use_is_named_with_what_to_do() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = run("artemis", "serve", "--port", str(port))
    last = result.stderr.strip().splitlines()[-1]
    assert result.returncode == 1
    assert f"cannot listen on 127.0.0.1:{port}: address already in use" in last, last
    assert "--port" in last and "ARTEMIS_URL" in last, last


def test_an_unreachable_service_names_the_url_and_how_to_change_it() -> None:
    result = run("artemis-client", "health", "--url", NOTHING_LISTENS, "--retries", "0")
    assert f"cannot reach the service at {NOTHING_LISTENS}/healthz" in result.stderr
    assert "--url or ARTEMIS_URL" in result.stderr
    shown = invoke("artemis-client", "plan", "--help").stdout
    assert "$ARTEMIS_URL" in " ".join(shown.split()), shown
    readme = (ROOT / "README.md").read_text()
    assert "ARTEMIS_URL" in readme and "--url" in readme


def test_a_missing_extra_is_named_with_its_make_target(tmp_path: Path) -> None:
    """What ``.venv-serve/bin/artemis world generate`` says: shapely is made unimportable, as
    in the service-only environment."""
    blocker = tmp_path / "sitecustomize.py"
    blocker.write_text(
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'shapely':\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
    )
    env = {"PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    result = run(
        "artemis", "world", "generate", "--out", str(tmp_path / "d"), "--split", "s",
        "--scenes", "1", env=env,
    )  # fmt: skip
    assert result.returncode == 2
    line = result.stderr.strip().splitlines()[-1]
    assert "'shapely'" in line and "artemis-planner[world]" in line and "make install" in line


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (("serve", "--bundle", "README.md"), "'README.md' is a file: a bundle is a folder"),
        (("serve", "--bundle", "bundles/nope"), "'bundles/nope' does not exist"),
    ],
    ids=["a file", "a missing folder"],
)
def test_a_wrong_bundle_path_says_what_it_is(argv: tuple[str, ...], says: str) -> None:
    result = run("artemis", *argv)
    assert result.returncode == 2 and says in result.stderr, result.stderr


@pytest.mark.parametrize(
    ("planner", "says"),
    [
        ("bundle:README.md", "bundle:README.md: is a file, not a bundle folder"),
        ("bundle:bundles/nope", "bundle:bundles/nope: no such folder"),
        ("bundle:bundles", "bundle:bundles: no manifest.json in that folder"),
        (f"url:{NOTHING_LISTENS}", f"cannot reach the service at {NOTHING_LISTENS}/readyz"),
    ],
    ids=["a file", "a missing folder", "a folder without manifest", "nothing listening"],
)
def test_a_wrong_planner_says_what_is_wrong(
    small_split: Path, tmp_path: Path, planner: str, says: str
) -> None:
    result = run(
        "artemis", "sim", "run", "--data", str(small_split), "--split", "two",
        "--planner", planner, "--out", str(tmp_path / "run"), "--scenarios", "1",
    )  # fmt: skip
    assert result.returncode == 2 and says in result.stderr, result.stderr


def sim_run(split: Path, out: Path, planner: str) -> subprocess.CompletedProcess[str]:
    done = invoke(
        "artemis", "sim", "run", "--planner", planner, "--data", str(split), "--split", "two",
        "--out", str(out), "--scenarios", "1", "--traffic", "non_reactive", "--no-progress",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="module")
def demo_run(small_split: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One rollout of the shipped bundle, run as the README's closed-loop line names it."""
    out = tmp_path_factory.mktemp("demo-run") / "run"
    sim_run(small_split, out, "bundle:bundles/artemis-demo")
    return out


def test_one_bundle_spelt_two_ways_resumes_one_run(small_split: Path, demo_run: Path) -> None:
    done = sim_run(small_split, demo_run, "bundle:./bundles/artemis-demo/")
    assert "1 already done, 0 to run" in done.stdout, done.stdout
    again = sim_run(small_split, demo_run, f"bundle:{DEMO}")
    assert "1 already done, 0 to run" in again.stdout, again.stdout
    recorded = json.loads((demo_run / "run.json").read_text())["planner"]
    assert recorded == "bundle:bundles/artemis-demo"


def test_asking_for_more_scenarios_than_a_split_has_says_so(small_split: Path) -> None:
    listed = invoke(
        "artemis", "sim", "scenarios", "--data", str(small_split), "--split", "two",
        "--scenarios", "20",
    )  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    count = int(listed.stdout.strip().splitlines()[-1].split()[0])
    assert count < 20
    assert f"asked for 20 scenarios, split 'two' has {count}" in listed.stderr, listed.stderr


def test_an_unknown_flag_gets_its_actions_usage() -> None:
    result = run("artemis-client", "plan", "--plt", "x")
    assert result.returncode == 2
    assert result.stderr.startswith("usage: artemis-client plan "), result.stderr
    assert "unrecognized arguments: --plt x" in result.stderr


def test_a_png_animation_points_at_the_filmstrip(demo_run: Path, tmp_path: Path) -> None:
    scenario = json.loads((demo_run / "run.json").read_text())["scenarios"][0]
    scenario_id = f"{scenario['log_name']}@{scenario['start_frame']:03d}"
    result = run(
        "artemis", "sim", "picture", "--run", str(demo_run), "--scenario", scenario_id,
        "--traffic", "non_reactive", "--out", str(tmp_path / "r.png"),
    )  # fmt: skip
    assert result.returncode == 2
    assert "a PNG is the filmstrip (add --filmstrip)" in result.stderr, result.stderr
