"""The layering of the README's folder table: core, world and service never import torch, the
model or the exporter; only the NAVSIM agent module imports the NAVSIM devkit."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "core": ("torch", "artemis.model", "artemis.export", "artemis.service", "onnx"),
    "world": ("torch", "artemis.model", "artemis.export", "artemis.service"),
    "service": ("torch", "artemis.model", "artemis.export", "onnx"),
    "navsim_agent": ("torch", "artemis.model", "artemis.export", "onnx"),
}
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


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_are_allowed(layer: str) -> None:
    bad = []
    for path in sorted((ROOT / layer).rglob("*.py")):
        bad += [
            f"{path.relative_to(ROOT)}: {module}"
            for module in sorted(imported_modules(path))
            if violates(module, FORBIDDEN[layer])
        ]
    assert not bad, "forbidden imports:\n" + "\n".join(bad)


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
    assert violates("torch", FORBIDDEN["core"]) and "torch" in found
    assert any(violates(m, FORBIDDEN["service"]) for m in found)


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
