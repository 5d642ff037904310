"""The runtime's Kalman filter is filterpy's, without scipy.stats until a likelihood is read.

Each check runs in a fresh interpreter: what matters is which modules a new runtime process
holds, and this test process has imported everything already.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# one filter, one update, then the figures that need filterpy.stats (its logpdf)
_FILTER = """
import json, sys
import numpy as np
{imports}
kf = KalmanFilter(dim_x=2, dim_z=1)
kf.x = np.array([0.0, 1.0]); kf.F = np.array([[1.0, 0.1], [0.0, 1.0]])
kf.H = np.array([[1.0, 0.0]]); kf.P *= 2.0; kf.R *= 0.5
kf.predict(); kf.update(np.array([0.3]))
before = "scipy.stats" in sys.modules
out = {{"x": kf.x.tolist(), "stats_before": before, "loglik": kf.log_likelihood,
        "lik": kf.likelihood, "mahal": kf.mahalanobis, "stats_after": "scipy.stats" in sys.modules,
        "stats_module": type(sys.modules["filterpy.stats"]).__name__}}
print(json.dumps(out))
"""


def _run(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout)


def test_the_runtime_side_imports_no_scipy_stats() -> None:
    code = ("import sys\n"
            "import invehicle.runtime.onnx_predictor, invehicle.runtime.build, invehicle.sync\n"
            "from invehicle.vehicle.state import StateEstimator\n"
            "print(sorted(m for m in ('scipy.stats', 'filterpy.stats', 'torch') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_likelihoods_load_filterpy_stats_and_equal_plain_filterpys() -> None:
    ours = _run(_FILTER.format(imports="from invehicle.vehicle.kalman import KalmanFilter"))
    plain = _run(_FILTER.format(imports="from filterpy.kalman import KalmanFilter"))
    assert ours["stats_before"] is False and plain["stats_before"] is True
    assert ours["stats_after"] is True and ours["stats_module"] == "module"
    for key in ("x", "loglik", "lik", "mahal"):
        assert ours[key] == pytest.approx(plain[key], rel=1e-12), key


def test_an_earlier_import_of_filterpy_is_left_as_it_is() -> None:
    code = _FILTER.format(imports="import filterpy.kalman\n"
                                  "from invehicle.vehicle.kalman import KalmanFilter")
    got = _run(code)
    assert got["stats_before"] is True and got["stats_module"] == "module"
