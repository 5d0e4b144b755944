"""Steps 2 and 5: plan fixed random inputs (with proposals and samples) with a bundle, on
whichever runtime this venv has, and save the results.

Usage: ``python plan_inputs.py BUNDLE OUT.npz``
"""

import sys

import numpy as np

from artemis.service.runtime import PlannerRuntime

bundle, out = sys.argv[1], sys.argv[2]
rt = PlannerRuntime(bundle, intra_op_threads=1)
rng = np.random.default_rng(5)
B = 8
camera = rng.random((B, *rt.camera_shape), dtype=np.float32)
lidar = (rng.random((B, *rt.lidar_shape), dtype=np.float32) < 0.1).astype(np.float32) * rng.random(
    (B, *rt.lidar_shape), dtype=np.float32
)
status = np.zeros((B, 8), np.float32)
status[np.arange(B), rng.integers(0, 4, B)] = 1
status[:, 4] = rng.uniform(0, 15, B)
status[:, 5:] = rng.normal(0, 0.5, (B, 3))
r = rt.plan(camera, lidar, status, proposals=True, samples=2, seed=3)
np.savez(
    out,
    trajectory=r.trajectory,
    initial=r.initial_trajectory,
    sigma=r.sigma,
    weights=r.router_weights,
    topk=r.topk_indices,
    proposals=r.proposals,
    samples=r.samples,
)
print("saved", out, r.trajectory.shape)
