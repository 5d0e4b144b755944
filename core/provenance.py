"""Where a result came from: the commit of the code that made it, recorded in bundle manifests
and in the study and table JSONs."""

from __future__ import annotations

import subprocess
from pathlib import Path

#: The checkout this package runs from (an editable install); outside git, no commit.
CHECKOUT = Path(__file__).resolve().parents[1]


def git_commit(root: Path = CHECKOUT) -> str | None:
    """The checked-out commit (with ``-dirty`` when tracked files have changes), or None outside
    git."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return f"{commit}-dirty" if dirty else commit
