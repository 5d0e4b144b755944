"""The scorer's inputs equal the devkit's to the bit (issue 32), so that checks decided by rounding
(a track dead ahead, whose relative angle is NaN or 0 by the last bit) go the same way.

The ego heading is read as pyquaternion reads it (navsim's loader), and plans are made global
with nuPlan's 3x3 transforms (``relative_to_absolute_poses``). On a token of the agreement
sweep (a rear-end plan at a dense crossing) one ulp of heading made our TTC 1 where the devkit
scored 0; tests/world/test_agreement_sweep.py regenerates it.
"""

from __future__ import annotations

import numpy as np
from pyquaternion import Quaternion

from artemis.core.geometry import yaw_from_quaternion
from artemis.world.scoring.states import to_global
from artemis.world.scoring.trajectory import devkit_to_global


def test_yaw_equals_pyquaternions_to_the_bit():
    rng = np.random.default_rng(0)
    quaternions = [rng.normal(size=4) for _ in range(300)]  # far from unit: normalised
    for _ in range(300):  # unit up to rounding: used as they are, as pyquaternion does
        yaw = rng.uniform(-np.pi, np.pi)
        q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        quaternions.append(q * (1.0 + rng.uniform(-4e-15, 4e-15)))
    for q in quaternions:
        assert yaw_from_quaternion(q) == Quaternion(*q).yaw_pitch_roll[0], q.tolist()


def test_plans_are_made_global_as_nuplan_does():
    rng = np.random.default_rng(1)
    origin = np.array([664017.2414252531, 5156951.096608004, 1.729528731592717])
    local = np.column_stack([rng.uniform(-50, 50, 8), rng.uniform(-5, 5, 8), rng.normal(size=8)])

    def matrix(x, y, heading):
        return np.array(
            [
                [np.cos(heading), -np.sin(heading), x],
                [np.sin(heading), np.cos(heading), y],
                [0, 0, 1],
            ]
        )

    product = matrix(*origin) @ np.array([matrix(*pose) for pose in local])
    expected = np.column_stack(
        [product[:, 0, 2], product[:, 1, 2], np.arctan2(product[:, 1, 0], product[:, 0, 0])]
    )
    assert np.array_equal(devkit_to_global(origin, local), expected)
    assert np.allclose(devkit_to_global(origin, local), to_global(origin, local), atol=1e-8)
