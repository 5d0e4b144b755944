"""The README's code runs as written: its Python blocks against a real ``artemis serve`` of the
shipped bundle, its "Try it" shell commands for real, and every other command it shows names a
program, make target or sub-command that exists. It opens with the two commands and fits on a
page: the rest lives in docs/."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "e2e"))

from service_server import ServerProcess, free_port  # noqa: E402

from artemis.cli import COMMANDS  # noqa: E402

README = ROOT / "README.md"
README_URL = "http://127.0.0.1:8000"
EXAMPLE_TOKEN = "630b29cab287dedd"
# Run for real, in a scratch folder holding a link to examples/; the environment prefix
# (.venv-serve/bin or .venv/bin) becomes this interpreter's, and ARTEMIS_URL the test server.
RUN_AS_WRITTEN = (
    ".venv-serve/bin/artemis-client plan --folder examples/scene --plot plan.png",
    ".venv/bin/artemis world generate --out data --split test --scenes 6 --seed 2",
    ".venv/bin/artemis world tokens --data data --split test --command right",
    f".venv/bin/artemis-client plan --scene data {EXAMPLE_TOKEN} --split test --plot plan.png",
)
MAX_BYTES = 10 * 1024
FIRST_COMMANDS = ["make serve", "make test"]
PROGRAMS = {"make", "docker", "podman", "artemis", "artemis-client", "torchrun"}
CLIENT_ACTIONS = {"plan", "experts", "model", "health"}


def code_blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", README.read_text(), flags=re.M | re.S)


def shell_commands() -> list[str]:
    """Every command line of the bash blocks, without its trailing comment."""
    lines = []
    for block in code_blocks("bash"):
        for line in block.splitlines():
            command = re.sub(r"\s+#.*$", "", line).strip()
            if command and not command.startswith("#"):
                lines.append(command)
    return lines


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    process = ServerProcess(
        ROOT / "bundles" / "artemis-demo", tmp_path_factory.mktemp("readme") / "server.log"
    )
    try:
        process.wait_ready()
        yield process
    finally:
        process.stop()


def run_shell(command: str, cwd: Path, server: ServerProcess) -> subprocess.CompletedProcess[str]:
    bin_dir = Path(sys.executable).parent
    command = re.sub(r"^\.venv(-serve)?/bin/", f"{bin_dir}/", command)
    env = {**os.environ, "ARTEMIS_URL": server.url, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    return subprocess.run(
        command, shell=True, cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def test_python_blocks_run_against_a_real_server(server: ServerProcess) -> None:
    blocks = code_blocks("python")
    assert blocks, "the README has no Python block"
    for block in blocks:
        assert README_URL in block, "a README block talks to the service at its default address"
        result = subprocess.run(
            [sys.executable, "-c", block.replace(README_URL, server.url)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, f"{block}\n--- stderr:\n{result.stderr[-3000:]}"
        assert "[[" in result.stdout and len(result.stdout.splitlines()) >= 3, result.stdout


def test_the_first_command_logs_no_warning(tmp_path: Path) -> None:
    """``make serve``'s server (``artemis serve`` with its defaults, the shipped bundle, no
    thread settings) starts, warms up and stops without one warning or error in its log."""
    (serve,) = re.findall(r"^serve:.*\n\t(.*)$", (ROOT / "Makefile").read_text(), flags=re.M)
    assert serve.startswith("$(SERVE_BIN)/artemis serve --host $(HOST) --port $(PORT)"), serve
    command = [sys.executable, "-m", "artemis.cli", "serve", "--host", "127.0.0.1"]
    command += ["--port", str(free_port())]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ARTEMIS_", "OMP_"))}
    log_path = tmp_path / "serve.log"
    with open(log_path, "wb") as log:
        process = subprocess.Popen(
            command,
            cwd=ROOT,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            deadline = time.monotonic() + 120
            while '"message": "ready"' not in log_path.read_text():
                assert process.poll() is None and time.monotonic() < deadline, log_path.read_text()
                time.sleep(0.1)
        finally:
            process.send_signal(signal.SIGTERM)
            assert process.wait(60) == 0, log_path.read_text()
    records = [json.loads(line) for line in log_path.read_text().splitlines()]
    loud = [r for r in records if r["level"] not in ("debug", "info")]
    assert not loud, loud


def test_sdk_example_plans_what_the_cli_plans(server: ServerProcess, tmp_path: Path) -> None:
    """The README's SDK block hard-codes the example scene's ego state: its plan must be the
    one ``artemis-client plan --folder examples/scene`` gets, within 1e-4 m."""
    (block,) = [b for b in code_blocks("python") if "PlanRequestBuilder()" in b]
    dump = "\nimport json\nprint('PLAN', json.dumps(plan.trajectory_array().tolist()))\n"
    sdk = subprocess.run(
        [sys.executable, "-c", block.replace(README_URL, server.url) + dump],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert sdk.returncode == 0, sdk.stderr[-3000:]
    (line,) = [x for x in sdk.stdout.splitlines() if x.startswith("PLAN ")]
    by_sdk = np.array(json.loads(line.removeprefix("PLAN ")))
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    cli = run_shell(
        f"{RUN_AS_WRITTEN[0].removesuffix(' --plot plan.png')} --json", tmp_path, server
    )
    assert cli.returncode == 0, cli.stderr[-3000:]
    by_cli = np.array(
        [[p["x"], p["y"], p["heading"]] for p in json.loads(cli.stdout)["trajectory"]]
    )
    assert by_sdk.shape == by_cli.shape == (8, 3)
    assert np.abs(by_sdk[:, :2] - by_cli[:, :2]).max() < 1e-4, (by_sdk, by_cli)
    detections = [x for x in sdk.stdout.splitlines() if x.startswith("[AgentOut(") or x == "[]"]
    assert detections and detections[0] != "[]", "the README's last line prints no vehicle"


def test_try_it_commands_run_as_written(server: ServerProcess, tmp_path: Path) -> None:
    commands = shell_commands()
    missing = [c for c in RUN_AS_WRITTEN if c not in commands]
    assert not missing, f"the README no longer shows {missing}"
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    outputs = {}
    for command in RUN_AS_WRITTEN:
        result = run_shell(command, tmp_path, server)
        assert result.returncode == 0, f"{command}\n{result.stderr[-3000:]}"
        outputs[command] = result.stdout
    folder_plan, _, tokens, token_plan = (outputs[c] for c in RUN_AS_WRITTEN)
    for printed in (folder_plan, token_plan):
        assert printed.startswith("plan of artemis-demo") and printed.rstrip().endswith(
            "plot: plan.png"
        ), printed
    assert (tmp_path / "plan.png").is_file()
    listed = [line.split() for line in tokens.splitlines()[1:]]
    assert [EXAMPLE_TOKEN, "right", "cross"] in [[r[0], r[3], r[4]] for r in listed], tokens
    assert {r[3] for r in listed} == {"right"}

    # The token the README names is the example scene: both plan the same.
    as_json = [
        run_shell(f"{RUN_AS_WRITTEN[i].removesuffix(' --plot plan.png')} --json", tmp_path, server)
        for i in (0, 3)
    ]
    by_folder, by_token = (json.loads(r.stdout)["trajectory"] for r in as_json)
    assert by_folder == by_token


def test_other_commands_name_what_exists() -> None:
    targets = set(re.findall(r"^([a-z][\w-]*):", (ROOT / "Makefile").read_text(), flags=re.M))
    for command in shell_commands():
        words = command.split()
        program = re.sub(r"^\.venv(-serve)?/bin/", "", words[0])
        assert program in PROGRAMS, f"README command {command!r}: unknown program"
        if program == "make":
            named = [w for w in words[1:] if "=" not in w]
            assert set(named) <= targets, f"{command!r}: no such make target"
        elif program == "artemis":
            assert words[1] in COMMANDS, f"{command!r}: no such artemis command"
        elif program == "artemis-client":
            assert words[1] in CLIENT_ACTIONS, f"{command!r}: no such artemis-client action"


def test_readme_opens_with_the_two_commands_and_fits_on_a_page() -> None:
    size = len(README.read_bytes())
    assert size <= MAX_BYTES, f"README.md is {size} bytes: move detail into docs/ (≤ {MAX_BYTES})"
    first = code_blocks("bash")[0]
    assert [re.sub(r"\s+#.*$", "", line) for line in first.splitlines()] == FIRST_COMMANDS, first


def test_what_the_readme_and_docs_write_is_ignored_by_git() -> None:
    """Following the README (and the docs' example commands) leaves ``git status`` clean."""
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    written = ["plan.png", "demo_plan.png", "data/x", "runs/x", "r.gif", "r.png", "scene.png"]
    written += ["results/paper/x", "bundles/my-bundle/manifest.json", "cache/x"]
    result = subprocess.run(
        ["git", "check-ignore", "--no-index", *written],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    ignored = set(result.stdout.split())
    assert ignored == set(written), sorted(set(written) - ignored)
