"""The inference-time levers' causal smoothing: only the past, NaN frames skipped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from invehicle.train.levers import causal_smooth


def test_causal_smooth_uses_only_the_past_and_skips_frames_not_ready() -> None:
    y = np.array([math.nan, 1.0, 0.0, math.nan, 0.0, 2.0])
    out = causal_smooth(y, 0.5)
    assert math.isnan(out[0]) and math.isnan(out[3])
    assert out[1:3].tolist() == [1.0, 0.5]
    assert out[4] == pytest.approx(0.25) and out[5] == pytest.approx(1.125)
    # changing a later prediction never changes an earlier output
    later = y.copy()
    later[5] = -7.0
    assert np.array_equal(causal_smooth(later, 0.5)[:5], out[:5], equal_nan=True)
    assert np.array_equal(causal_smooth(y, 0.0), y, equal_nan=True)  # a = 0: no smoothing


def test_photometric_jitter_is_per_item_and_leaves_the_batches_alone() -> None:
    from invehicle.train.tasks import _jitter_rng, photometric

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (4, 15, 8, 8, 3), dtype=np.uint8)
    out = photometric(frames, 0.3, np.random.default_rng(1), luma_only=False)
    assert out.dtype == np.uint8 and out.shape == frames.shape
    # one draw per clip: within a clip, pixels of equal value map to one value
    clip = frames[0].reshape(-1)
    for v in np.unique(clip)[:5]:
        assert len(np.unique(out[0].reshape(-1)[clip == v])) == 1
    yuv = photometric(frames, 0.3, np.random.default_rng(1), luma_only=True)
    assert np.array_equal(yuv[..., 1:], frames[..., 1:]) and not np.array_equal(yuv, frames)
    assert np.array_equal(photometric(frames, 0.0, np.random.default_rng(1), False), frames)
    # the batches' own generator is not advanced by the jitter's
    a, b = np.random.default_rng([0, 3]), np.random.default_rng([0, 3])
    _jitter_rng(a).uniform(size=100)
    assert a.integers(1 << 30) == b.integers(1 << 30)
