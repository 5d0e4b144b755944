"""The real kustomize for the deploy tests: ``kubectl kustomize`` (kustomize v5 is built into
kubectl), or a standalone ``kustomize build`` where only that is installed, both offline.
Where neither is on the PATH the tests that render skip, saying so; ``.ci/run`` provides one.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

KUBECTL = shutil.which("kubectl")
KUSTOMIZE = shutil.which("kustomize")
MISSING = "neither kubectl (kustomize built in) nor kustomize is installed"


def kustomize_command(directory: Path) -> list[str]:
    if KUBECTL:
        return [KUBECTL, "kustomize", str(directory)]
    if KUSTOMIZE:
        return [KUSTOMIZE, "build", str(directory)]
    pytest.skip(MISSING)


def documents(text: str) -> list[dict[str, Any]]:
    """The non-empty YAML documents of a stream."""
    return [doc for doc in yaml.safe_load_all(text) if doc]


def load_documents(path: Path) -> list[dict[str, Any]]:
    """The non-empty YAML documents of a file."""
    return documents(path.read_text())


def render(directory: Path) -> list[dict[str, Any]]:
    """The resources ``kubectl kustomize directory`` renders, in its order."""
    result = subprocess.run(
        kustomize_command(directory), capture_output=True, text=True, timeout=120
    )
    if result.returncode != 0:
        raise AssertionError(f"kustomize {directory} failed:\n{result.stderr}")
    return documents(result.stdout)
