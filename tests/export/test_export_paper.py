"""The paper config (two ResNet-34 branches, d_model 256) exports with parity on one input.

Its export takes several minutes on 2 shared CPU cores, beyond the suite's budget, so it runs
only with ``ARTEMIS_PAPER_EXPORT=1`` (the CI's slow job sets it).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from export_helpers import perturbed_model

from artemis.core.manifest import load_bundle_manifest
from artemis.export.build import ExportOptions, export_bundle
from artemis.export.parity import calibrate_batchnorm, check_parity, random_inputs
from artemis.model.config import paper_config
from artemis.service.runtime import PlannerRuntime

ENABLED = os.environ.get("ARTEMIS_PAPER_EXPORT") == "1"


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.skipif(not ENABLED, reason="set ARTEMIS_PAPER_EXPORT=1 (export takes minutes)")
def test_paper_config_exports_with_parity(tmp_path: Path) -> None:
    model = calibrate_batchnorm(perturbed_model(paper_config()))
    result = export_bundle(model, tmp_path / "paper", ExportOptions(parity_batch=1))
    assert result.parity.ok, result.parity.summary()
    manifest = load_bundle_manifest(result.bundle)
    assert manifest.config["name"] == "paper"
    assert manifest.graphs.perception.input("camera").shape == ("batch", 3, 256, 1024)
    runtime = PlannerRuntime(result.bundle, intra_op_threads=1)
    report = check_parity(model, runtime, random_inputs(model, 1, seed=5), samples=1)
    assert report.ok, report.summary()
