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
