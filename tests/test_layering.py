"""The layering of the README's folder table, one way and enforced: each rule names a folder,
the modules no file in it may import, and why; only the NAVSIM agent module imports the NAVSIM
devkit."""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SDK = "clients/python"


@dataclass(frozen=True)
class Rule:
    """No file under ``folder`` imports a module of ``forbidden``, because of ``reason``."""

    folder: str
    forbidden: tuple[str, ...]
    reason: str


FORBIDDEN = (
    Rule(
        "core",
        ("torch", "onnx"),
        "core (features, configs, the manifest) runs in the torch-free serving image",
    ),
    Rule(
        "core",
        (
            "artemis.model",
            "artemis.export",
            "artemis.service",
            "artemis.world",
            "artemis.sim",
            "artemis_client",
        ),
        "core is the bottom layer: every other layer imports it, so it imports none of them",
    ),
    Rule("world", ("torch",), "the world (generation, reading, scoring) runs without torch"),
    Rule(
        "world",
        ("artemis.model", "artemis.export", "artemis.service", "artemis.sim", "artemis_client"),
        "the world is data and scoring: planners reach it from above (artemis eval, artemis "
        "sim), it never reaches for a model, the exporter, the service or the simulator",
    ),
    Rule(
        "service",
        ("torch", "onnx"),
        "the service runs a bundle with onnxruntime alone: its image has neither torch nor onnx",
    ),
    Rule(
        "service",
        ("artemis.model", "artemis.export", "artemis.sim"),
        "the service serves an exported bundle, never the code that trained, exported or "
        "simulates it",
    ),
    Rule(
        "service",
        ("artemis.world",),
        "the service plans from a request's sensors, not from a dataset: reading logs and "
        "scoring belong to the world",
    ),
    Rule(
        "service",
        ("artemis_client",),
        "the SDK is the service's client: the server must not depend on what calls it",
    ),
    Rule(
        "sim",
        ("torch", "artemis.model", "artemis.export"),
        "artemis sim runs torch-free: a checkpoint planner imports the model lazily through "
        "artemis eval's planner, inside the function that builds it",
    ),
    Rule(
        "navsim_agent",
        ("torch", "artemis.model", "artemis.export", "onnx"),
        "the NAVSIM agent plans with a bundle (onnxruntime) or a service inside the devkit's "
        "environment, which has no torch of ours",
    ),
    Rule(
        "model",
        ("artemis.service", "artemis_client"),
        "the model is trained and exported; serving and calling the service are applications "
        "(artemis eval lives in artemis/)",
    ),
    Rule(
        SDK,
        ("artemis",),
        "the SDK installs alone (pip install clients/python): the planner package is not there",
    ),
)
DEVKIT = ("navsim", "nuplan")
DEVKIT_MODULE = ROOT / "navsim_agent" / "agent.py"
PROJECT_FOLDERS = (
    "artemis",
    "core",
    "world",
    "model",
    "export",
    "service",
    "navsim_agent",
    "clients",
)


def imported_modules(path: Path) -> set[str]:
    """Every module named by an import statement anywhere in the file (functions included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def violates(module: str, forbidden: tuple[str, ...]) -> bool:
    return any(module == f or module.startswith(f + ".") for f in forbidden)


def breaches(rule: Rule) -> list[str]:
    """``path: module`` for every import under the rule's folder that the rule forbids."""
    return [
        f"{path.relative_to(ROOT)}: {module}"
        for path in sorted((ROOT / rule.folder).rglob("*.py"))
        for module in sorted(imported_modules(path))
        if violates(module, rule.forbidden)
    ]


@pytest.mark.parametrize(
    "rule", FORBIDDEN, ids=[f"{r.folder}-{'-'.join(r.forbidden)}" for r in FORBIDDEN]
)
def test_layer_imports_are_allowed(rule: Rule) -> None:
    assert (ROOT / rule.folder).is_dir(), rule.folder
    bad = breaches(rule)
    assert not bad, (
        f"{rule.folder} must not import {', '.join(rule.forbidden)}: {rule.reason}.\n"
        + "\n".join(bad)
    )


def test_only_the_agent_module_imports_the_navsim_devkit() -> None:
    bad = [
        f"{path.relative_to(ROOT)}: {module}"
        for folder in PROJECT_FOLDERS
        for path in sorted((ROOT / folder).rglob("*.py"))
        if path != DEVKIT_MODULE
        for module in sorted(imported_modules(path))
        if violates(module, DEVKIT)
    ]
    assert not bad, "the NAVSIM devkit imported outside navsim_agent/agent.py:\n" + "\n".join(bad)
    assert any(violates(m, DEVKIT) for m in imported_modules(DEVKIT_MODULE))


def test_checker_catches_a_torch_import(tmp_path: Path) -> None:
    sample = tmp_path / "x.py"
    sample.write_text("def f():\n    from torch import nn\n    import artemis.model.config\n")
    found = imported_modules(sample)
    assert violates("torch", FORBIDDEN[0].forbidden) and "torch" in found
    assert any(violates(m, ("artemis.model",)) for m in found)


def test_a_breach_names_the_rule_and_its_reason(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "sdk").mkdir()
    (tmp_path / "sdk" / "x.py").write_text(
        "import artemis_client\nfrom artemis.core import config\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    rule = Rule("sdk", ("artemis",), "it installs alone")
    assert breaches(rule) == ["sdk/x.py: artemis.core"]
    with pytest.raises(AssertionError, match="sdk must not import artemis: it installs alone"):
        test_layer_imports_are_allowed(rule)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["artemis", *parts])


@pytest.mark.parametrize("layer", ["core", "world", "service"])
def test_importing_layer_loads_no_torch(layer: str) -> None:
    modules = [module_name(p) for p in sorted((ROOT / layer).rglob("*.py"))]
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
