"""The runtime takes its routing from the manifest's resolved model config, never a default."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from service_bundle import BundleFiles

from artemis.core.manifest import MANIFEST_FILE, BundleError
from artemis.service.runtime import PlannerRuntime


def _edited(source: Path, target: Path, change: Callable[[dict], object]) -> Path:
    shutil.copytree(source, target)
    data = json.loads((target / MANIFEST_FILE).read_text())
    change(data["model_config"]["planner"])
    (target / MANIFEST_FILE).write_text(json.dumps(data))
    return target


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda p: p.pop("routing"), r"planner\.routing must be one of .* got None"),
        (lambda p: p.update(routing="random"), r"planner\.routing .* got 'random'"),
        (
            lambda p: (p.update(routing="forced"), p.pop("forced_expert")),
            r"planner\.forced_expert must be an expert index .* got None",
        ),
        (
            lambda p: p.update(routing="forced", forced_expert=99),
            r"planner\.forced_expert .* got 99",
        ),
    ],
)
def test_missing_or_bad_routing_field_is_a_bundle_error(
    bundle_files: BundleFiles, tmp_path: Path, change, message: str
) -> None:
    bundle = _edited(bundle_files.bundle, tmp_path / "bundle", change)
    with pytest.raises(BundleError, match=message):
        PlannerRuntime(bundle, intra_op_threads=1, verify=False)


def test_forced_routing_reads_the_manifest(bundle_files: BundleFiles, tmp_path: Path) -> None:
    bundle = _edited(
        bundle_files.bundle,
        tmp_path / "bundle",
        lambda p: p.update(routing="forced", forced_expert=2),
    )
    runtime = PlannerRuntime(bundle, intra_op_threads=1, verify=False)
    assert (runtime.routing, runtime.forced_expert) == ("forced", 2)
