"""Can this installation serve? Decode a JPEG and a PNG camera as ``/plan`` does, load the
bundle into onnxruntime and plan once (the Docker build runs it on the slimmed image).

    python -m artemis.service.selfcheck [BUNDLE]
"""

from __future__ import annotations

import base64
import io
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from artemis.service.decode import IMAGE_FORMATS, decode_image
from artemis.service.runtime import PlannerRuntime
from artemis.service.settings import settings_from_env


def check(bundle: Path) -> str:
    """One line on success; raises on the first thing that does not work."""
    pixels = np.random.default_rng(0).integers(0, 255, (36, 64, 3), dtype=np.uint8)
    for fmt in IMAGE_FORMATS:
        buffer = io.BytesIO()
        Image.fromarray(pixels).save(buffer, format=fmt)
        decoded = decode_image(base64.b64encode(buffer.getvalue()).decode(), fmt, 64 * 36)
        if decoded.shape != pixels.shape:
            raise RuntimeError(f"{fmt} decoded to {decoded.shape}, expected {pixels.shape}")
    runtime = PlannerRuntime(bundle, intra_op_threads=1)
    runtime.warmup()
    return f"selfcheck: {'/'.join(IMAGE_FORMATS)} decode, {bundle} loads and plans"


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    bundle = Path(args[0]) if args else settings_from_env().bundle_dir
    print(check(bundle))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
