"""The in-vehicle runtime (``invehicle run``): the pipeline's threads and its run folder.

* :mod:`.pipeline` - :class:`Runtime`: reader -> estimator -> aligner -> model -> safety ->
  commander, every stage injected;
* :mod:`.build` - :func:`open_runtime` opens the real stages from specs (bus, camera,
  checkpoint, profile, safety file);
* :mod:`.runfolder` - the append-only, flushed run folder (bus.log, frames.csv, commands.csv,
  transitions.jsonl, summary.json, run.toml);
* :mod:`.latency` - frame-to-command latency (which command first carried each prediction);
* :mod:`.summary`, :mod:`.report` - the numbers, RMSE against the bus angle, plots;
* :mod:`.drive_replay` - a recorded drive played as a live car (``invehicle replay DRIVE``).

Nothing here imports torch until a checkpoint is opened.
"""

from .build import ENGAGE_MODES, RuntimeConfig, open_runtime
from .pipeline import Runtime
from .predictor import Predictor, load_predictor

__all__ = ["ENGAGE_MODES", "Runtime", "RuntimeConfig", "open_runtime", "Predictor",
           "load_predictor"]
