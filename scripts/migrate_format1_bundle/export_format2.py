"""Step 4, with the format-2 code: the planner graphs from the recovered weights; perception
and refinement graphs copied from the format-1 bundle as they are; a format-2 manifest.

The old graph's optimizer had merged the never-trained expert_4's LayerNorm weights and
biases into shared all-ones / all-zeros constants, so they are not recovered by name: they
are set to their initial values (LayerNorm weight 1, every bias 0). Step 6 checks the result.

Usage: ``python export_format2.py OLD_BUNDLE PLANNER.pt NEW_BUNDLE``
"""

import dataclasses
import json
import shutil
import sys
from pathlib import Path

import torch

from artemis.core.manifest import PrecisionSpec, Provenance
from artemis.export.bundle import git_commit, write_manifest
from artemis.export.onnx_export import example_inputs, export_graph, export_model, graph_wrappers
from artemis.model.artemis_model import ArtemisModel
from artemis.model.config import ArtemisConfig

old_dir, state_path, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
old = json.loads((old_dir / "manifest.json").read_text())
config = ArtemisConfig.from_dict(old["model_config"])
# A format-1 model was trained on full-size JPEG decoding; draft decoding moves the demo
# bundle's plans by 0.34 m on average (bench/results/serving_accuracy_demo.json), so its
# preprocessing keeps full-size decoding.
camera = dataclasses.replace(config.features.camera, jpeg_draft=False)
config = config.replace(features=dataclasses.replace(config.features, camera=camera))
model = ArtemisModel(config)
state = torch.load(state_path)
current = model.state_dict()
for name in [n for n, _ in model.named_parameters() if n.startswith("planner.") and n not in state]:
    if name.split(".")[1] in ("query_embed", "pos_embed", "ego_mlp"):
        continue  # perception.onnx holds these; the planner graphs do not use them
    # deduplicated in the format-1 graph with an all-ones (LayerNorm weight) or all-zeros
    # (bias) initializer: the never-trained expert_4 still has its initial values
    is_norm_weight = ".norm" in name and name.endswith(".weight")
    state[name] = (torch.ones_like if is_norm_weight else torch.zeros_like)(current[name])
missing, unexpected = model.load_state_dict(state, strict=False)
assert not unexpected, unexpected
model = export_model(model)
examples = example_inputs(model)
out.mkdir(parents=True)
for graph, wrapper in graph_wrappers(model).items():
    if graph in ("perception", "refinement"):
        shutil.copy(old_dir / f"{graph}.onnx", out / f"{graph}.onnx")
        continue
    export_graph(
        wrapper.eval(), examples[graph], graph, out / f"{graph}.onnx", 18, config.planner.num_steps
    )
prov = old["provenance"]
manifest = write_manifest(
    out,
    config,
    name=old["name"],
    version=old["version"],
    command_to_expert=old["experts"]["command_to_expert"],
    precision=PrecisionSpec(),
    provenance=Provenance(
        data=prov["data"],
        seed=prov["seed"],
        commit=git_commit(),
        checkpoint=f"{prov['checkpoint']} (planner weights recovered from the format-1 bundle's decoder_step.onnx; perception.onnx and refinement.onnx carried over unchanged)",
    ),
    scores=old["scores"],
)
print("wrote", out, len(manifest.graphs.items()), "graphs")
