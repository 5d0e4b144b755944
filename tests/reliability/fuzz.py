"""Schemathesis (``--checks all``) against a live server's ``/openapi.json``, summarised.

``run_fuzz`` runs the schemathesis CLI once per pass with the hooks of ``fuzz_hooks.py`` and
an NDJSON report, then counts over the reports: cases sent, answers by status and by
generation mode (positive: schema-valid; negative: schema-invalid), 5xx answers, and failed
checks by name (the conformance ones are the schema violations). A pass in mode ``all``
draws only a few hundred positive ``/plan`` cases however many it is allowed, so the long run
adds a positive-only pass. Used by ``test_fuzz.py`` (a few hundred cases) and by
``bench/reliability.py fuzz`` (the committed run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
SCHEMA_CHECKS = frozenset(
    {
        "status_code_conformance",
        "content_type_conformance",
        "response_schema_conformance",
        "response_headers_conformance",
    }
)


@dataclass(frozen=True)
class FuzzPass:
    """One schemathesis run: its generation mode, examples per operation and phases."""

    max_examples: int
    mode: str = "all"
    phases: str = "examples,coverage,fuzzing"


def schemathesis_command(url: str, run: FuzzPass, report_dir: Path, seed: int) -> list[str]:
    executable = Path(sys.executable).with_name("schemathesis")
    return [
        str(executable),
        "run",
        f"{url}/openapi.json",
        "--checks",
        "all",
        "--mode",
        run.mode,
        "--phases",
        run.phases,
        "--max-examples",
        str(run.max_examples),
        "--seed",
        str(seed),
        "--workers",
        "1",
        "--request-timeout",
        "60",
        "--report",
        "ndjson",
        "--report-dir",
        str(report_dir),
        "--no-color",
    ]


def summarise(reports: list[Path]) -> dict[str, Any]:
    """Counts over every recorded interaction of the NDJSON reports."""
    statuses: Counter[str] = Counter()
    by_mode: dict[str, Counter[str]] = {}
    by_operation: Counter[str] = Counter()
    failed_checks: Counter[str] = Counter()
    failures: list[dict[str, Any]] = []
    lines = [line for report in reports for line in report.read_text().splitlines()]
    for line in lines:
        event = json.loads(line)
        finished = event.get("ScenarioFinished")
        if not finished:
            continue
        recorder = finished["recorder"]
        for case_id, interaction in recorder.get("interactions", {}).items():
            response = interaction.get("response") or {}
            status = str(response.get("status_code", "no response"))
            case = recorder["cases"].get(case_id, {}).get("value", {})
            mode = case.get("meta", {}).get("generation", {}).get("mode", "unknown")
            statuses[status] += 1
            by_mode.setdefault(mode, Counter())[status] += 1
            by_operation[recorder["label"]] += 1
        for case_id, checks in recorder.get("checks", {}).items():
            for check in checks:
                if check["status"] == "failure":
                    failed_checks[check["name"]] += 1
                    failures.append({"label": recorder["label"], "case": case_id, **check})
    cases = sum(statuses.values())
    server_errors = sum(n for status, n in statuses.items() if status.startswith("5"))
    return {
        "cases": cases,
        "statuses": dict(sorted(statuses.items())),
        "by_mode": {mode: dict(sorted(c.items())) for mode, c in sorted(by_mode.items())},
        "by_operation": dict(sorted(by_operation.items())),
        "server_errors": server_errors,
        "schema_violations": sum(failed_checks[name] for name in SCHEMA_CHECKS),
        "failed_checks": dict(sorted(failed_checks.items())),
        "share_200": round(statuses.get("200", 0) / cases, 4) if cases else 0.0,
        "failures": failures[:20],
    }


def run_fuzz(
    url: str, passes: list[FuzzPass], report_dir: Path, seed: int = 0, timeout_s: float = 600
) -> dict[str, Any]:
    """Run schemathesis against ``url`` once per pass; the summary of all, the exit codes and
    the output tail of the last."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
        "SCHEMATHESIS_HOOKS": "fuzz_hooks",
    }
    reports, exit_codes, output = [], [], ""
    for i, run in enumerate(passes):
        folder = report_dir / f"pass{i}"
        folder.mkdir(parents=True, exist_ok=True)
        result = subprocess.run(
            schemathesis_command(url, run, folder, seed),
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=env,
            cwd=folder,
        )
        reports += sorted(folder.glob("*.ndjson"))
        exit_codes.append(result.returncode)
        output = result.stdout[-3000:]
    return {
        "passes": [vars(run) for run in passes],
        **summarise(reports),
        "exit_codes": exit_codes,
        "output_tail": output,
    }
