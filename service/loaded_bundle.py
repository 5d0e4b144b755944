"""A bundle read once: its directory, parsed manifest and digest, handed on from start-up.

``artemis serve`` loads and verifies the bundle before uvicorn starts (a bad one ends with one
line); the app and the runtime then take this result instead of parsing and hashing again.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from artemis.core.manifest import Manifest, bundle_digest, load_bundle_manifest


@dataclass(frozen=True)
class LoadedBundle:
    """``manifest`` parsed from ``path``; ``verified``: every graph's sha256 was checked.

    It is path-like (``os.fspath`` gives its directory), so code that takes a bundle
    directory takes it as well."""

    path: Path
    manifest: Manifest
    digest: str
    verified: bool

    def __fspath__(self) -> str:
        return os.fspath(self.path)


def load_bundle(bundle_dir: str | os.PathLike[str], verify: bool = True) -> LoadedBundle:
    """Parse (and with ``verify`` check the checksums of) ``bundle_dir`` once; raises
    :class:`artemis.core.manifest.BundleError` naming what is wrong."""
    if isinstance(bundle_dir, LoadedBundle) and (bundle_dir.verified or not verify):
        return bundle_dir
    path = Path(bundle_dir)
    manifest = load_bundle_manifest(path, verify=verify)
    return LoadedBundle(path, manifest, bundle_digest(path), verify)
