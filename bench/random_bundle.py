"""Export a seeded random-weight bundle of a model preset (for serving benchmarks).

The weights are ``torch.manual_seed(seed)`` initialisation with BatchNorm statistics
calibrated on random inputs and the Gaussian head calmed to a trained head's range
(:mod:`artemis.export.parity`), so the paper config is as well conditioned as a trained
model; the export runs the usual parity gate.

Usage: ``python bench/random_bundle.py --config paper --out runs/bench/paper [--seed 0]
[--precision int8] [--decoder-precision int8]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from artemis.export.build import DECODER_PRECISIONS, PRECISIONS, ExportOptions, export_bundle
from artemis.export.parity import calibrate_batchnorm, calm_gaussian_head
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import PRESETS


def random_model(config_name: str, seed: int) -> ArtemisModel:
    torch.manual_seed(seed)
    model = ArtemisModel(PRESETS[config_name]())
    return calm_gaussian_head(calibrate_batchnorm(model)).eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="paper", choices=sorted(PRESETS))
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parity-batch", type=int, default=1)
    parser.add_argument("--precision", choices=PRECISIONS, default="fp32", help="perception")
    parser.add_argument("--decoder-precision", choices=DECODER_PRECISIONS, default="fp32")
    args = parser.parse_args()
    start = time.perf_counter()
    result = export_bundle(
        random_model(args.config, args.seed),
        args.out,
        ExportOptions(
            name=f"artemis-{args.config}-random-{args.seed}",
            data=f"random weights (seed {args.seed}), BatchNorm calibrated on random inputs",
            parity_batch=args.parity_batch,
            precision=args.precision,
            decoder_precision=args.decoder_precision,
            force=True,
        ),
    )
    print(f"{result.bundle}: {result.parity.summary()} ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
