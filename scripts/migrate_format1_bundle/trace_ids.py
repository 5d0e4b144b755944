"""Step 1, with the format-1 code: export the dense decoder_step graph of the bundle's
config with every planner parameter element set to its own index, so each initializer of the
shipped graph can be traced back to the parameter elements it holds.

Usage: ``python trace_ids.py OLD_BUNDLE IDS_DIR``
"""

import json
import sys
from pathlib import Path

import torch

from artemis.export.onnx_export import export_graphs
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig

bundle, out = Path(sys.argv[1]), Path(sys.argv[2])
config = ArtemisConfig.from_dict(json.loads((bundle / "manifest.json").read_text())["model_config"])
model = ArtemisModel(config).eval()
offset = 0
with torch.no_grad():
    for name, p in model.named_parameters():
        if name.startswith("planner."):
            p.copy_(torch.arange(offset, offset + p.numel(), dtype=torch.float32).reshape(p.shape))
            offset += p.numel()
print("planner elements", offset)
assert offset < 2**24
export_graphs(model, out)
