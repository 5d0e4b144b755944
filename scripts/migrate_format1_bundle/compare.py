"""Step 6: compare the two bundles' plans of the same inputs; record it as the new parity.

Usage: ``python compare.py OLD.npz NEW.npz NEW_BUNDLE``
"""

import json
import sys
from pathlib import Path

import numpy as np

old, new = np.load(sys.argv[1]), np.load(sys.argv[2])
manifest_path = Path(sys.argv[3]) / "manifest.json"
names = {
    "trajectory": "trajectory",
    "initial": "initial_trajectory",
    "sigma": "sigma",
    "weights": "router_weights",
    "proposals": "proposals",
    "samples": "samples",
}
parity = {
    f"max_abs_{name}": float(np.abs(old[key].astype(float) - new[key].astype(float)).max())
    for key, name in names.items()
}
parity["topk_agreement"] = float((old["topk"] == new["topk"]).mean())
manifest = json.loads(manifest_path.read_text())
manifest["parity"] = parity
manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
print(parity)
