"""The plan options, declared once in core for the runtime, the service and export parity."""

from __future__ import annotations

import numpy as np
import pytest

from artemis.core.plan import PlanOptions, sample_noise


def test_defaults_validation_and_keywords() -> None:
    assert PlanOptions().as_kwargs() == {"proposals": False, "samples": 0, "seed": None}
    assert PlanOptions(proposals=True, samples=2, seed=3).as_kwargs() == {
        "proposals": True,
        "samples": 2,
        "seed": 3,
    }
    with pytest.raises(ValueError, match="samples must be >= 0, got -1"):
        PlanOptions(samples=-1)


def test_noise_is_the_seeded_sample_noise() -> None:
    noise = PlanOptions(samples=3, seed=9).noise(num_steps=8, batch=2)
    expected = sample_noise(np.random.default_rng(9), 3, 8, 2)
    assert noise.shape == (8, 3, 2, 3) and noise.dtype == np.float32
    np.testing.assert_array_equal(noise, expected)
