"""filterpy's Kalman filter, loaded without the 40 MB of scipy.stats it does not use here.

Every module of ``filterpy.kalman`` does ``from filterpy.stats import logpdf``, and
``filterpy.stats`` imports ``scipy.stats`` at its top. That adds about 40 MB of resident memory
to every runtime process (measured with ``tools/bench/runtime.py``; the ONNX runtime's budget
is 150 MB, issue 14) for ``logpdf``, which filterpy calls only when a filter's
``log_likelihood``, ``likelihood`` or ``mahalanobis`` is read. This project never reads them
on the steering path, but a caller may.

So, when ``filterpy.stats`` is not imported yet, a stand-in takes its place in ``sys.modules``
before ``filterpy.kalman`` is imported. Its ``logpdf`` loads the real ``filterpy.stats`` on its
first call and hands over to it, so a likelihood read still gets filterpy's own value; any other
name loads the real module too. Whoever imports ``filterpy.stats`` after that gets the real
module. Written by hand: no library defers another package's import of a name.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

__all__ = ["KalmanFilter", "Q_continuous_white_noise", "kf_predict", "STATS"]

STATS = "filterpy.stats"


def _real_stats() -> types.ModuleType:
    """The real filterpy.stats, imported now if it is not yet (the stand-in leaves for it)."""
    if isinstance(sys.modules.get(STATS), _DeferredStats):
        del sys.modules[STATS]
    return importlib.import_module(STATS)


class _DeferredStats(types.ModuleType):
    """Stands in for filterpy.stats while filterpy.kalman is imported (module docstring)."""

    @staticmethod
    def logpdf(*args: Any, **kwargs: Any) -> Any:
        return _real_stats().logpdf(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):  # the import system asking what kind of module this is
            raise AttributeError(name)
        return getattr(_real_stats(), name)


_stand_in = (_DeferredStats(STATS, "stand-in for filterpy.stats until first use")
             if STATS not in sys.modules and "filterpy.kalman" not in sys.modules else None)
if _stand_in is not None:
    sys.modules[STATS] = _stand_in
try:
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter
    from filterpy.kalman import predict as kf_predict
finally:  # from here on an import of filterpy.stats loads the real one
    if _stand_in is not None and sys.modules.get(STATS) is _stand_in:
        del sys.modules[STATS]
