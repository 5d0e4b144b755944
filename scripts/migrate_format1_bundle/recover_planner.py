"""Step 3: the planner weights of a format-1 bundle, from its decoder_step graph and the
traced ids (an initializer absent from the old graph was deduplicated by its optimizer; see
export_format2.py).

Usage: ``python recover_planner.py OLD_BUNDLE IDS_DIR OUT.pt``
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig

bundle, ids_dir, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
config = ArtemisConfig.from_dict(json.loads((bundle / "manifest.json").read_text())["model_config"])


def inits(path):
    return {i.name: numpy_helper.to_array(i) for i in onnx.load(str(path)).graph.initializer}


ids, old = inits(ids_dir / "decoder_step.onnx"), inits(bundle / "decoder_step.onnx")
model = ArtemisModel(config)
params = [(n, p) for n, p in model.named_parameters() if n.startswith("planner.")]
total = sum(p.numel() for _, p in params)
flat = np.full(total, np.nan, dtype=np.float64)
for name, id_array in ids.items():
    if name not in old:
        print("only in the id graph:", name)
        continue
    a, b = id_array.astype(np.float64).ravel(), old[name].astype(np.float64).ravel()
    if a.shape != b.shape:
        print("shape differs", name, id_array.shape, old[name].shape)
        continue
    integral = (a == np.round(a)) & (a >= 0) & (a < total)
    if not integral.all():
        # a constant of the graph itself (no parameter behind it): must be equal as is
        if not np.array_equal(a, b):
            print("non-parameter constant differs:", name, a[:4], b[:4])
        continue
    idx = a.astype(np.int64)
    prev = flat[idx]
    clash = ~np.isnan(prev) & (prev != b)
    if clash.any():
        print("inconsistent", name, int(clash.sum()))
    flat[idx] = b
offset, state, unset = 0, {}, []
for name, p in params:
    chunk = flat[offset : offset + p.numel()]
    offset += p.numel()
    if np.isnan(chunk).any():
        unset.append((name, int(np.isnan(chunk).sum())))
        continue
    state[name] = torch.from_numpy(chunk.reshape(p.shape).astype(np.float32))
print("recovered", len(state), "of", len(params), "planner parameters; not in decoder_step:", unset)
torch.save(state, out)
