"""The README's code runs as written: its Python blocks against a real ``artemis serve`` of the
shipped bundle, its "Try it" shell commands for real, and every other command it shows names a
program, make target or sub-command that exists. It opens with the two commands and fits on a
page: the rest lives in docs/."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "e2e"))

from service_server import ServerProcess  # noqa: E402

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
