"""``open_runtime(config)``: the real stages behind ``invehicle run``, opened from specs.

Every stage can be handed in instead (``bus=``, ``camera=``, ``predictor=``), which is how
the HIL tests inject faults into a real runtime process (a bus whose receive fails, a model
that returns NaN) without a second code path. Whatever is opened here is closed at
:meth:`Runtime.stop`; what is handed in is the caller's.

Engage policies (``engage``):

* ``manual`` (the default, for a real car): READY is shown, but steering starts only on an
  engage request (the CLI: SIGUSR1 or Enter on a terminal; SIGUSR2 or Enter again disengages);
* ``auto``: engage whenever READY (simulation, demo, replay): every check still applies;
* ``off``: never engage (shadow mode: predictions and enable=0 commands only).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path

import can

from .. import __version__
from ..bus.spec import open_bus, parse_bus_spec
from ..camera.frame import CameraSource
from ..camera.registry import open_camera, parse_camera_spec
from ..control.limits import load_safety_config
from ..control.safety import Safety
from ..errors import ConfigError
from ..realtime import RUNTIME_PRIORITY, request_realtime
from ..timecheck import check_clock_offset
from ..vehicle.profile import load_profile
from .pipeline import Runtime
from .predictor import Predictor, file_sha256, load_predictor
from .runfolder import RunFolder, new_run_dir

__all__ = ["ENGAGE_MODES", "RuntimeConfig", "open_runtime"]

log = logging.getLogger(__name__)

ENGAGE_MODES = ("manual", "auto", "off")


@dataclass(frozen=True)
class RuntimeConfig:
    """What ``invehicle run`` was asked for; paths as given."""

    bus: str
    camera: str
    checkpoint: str
    vehicle: str = "dbw"
    predictor: str = "streaming"
    engine: str = "auto"  # auto | torch | onnx (invehicle.runtime.predictor.choose_engine)
    engage: str = "manual"
    out: str | None = None  # the run folder itself; None: a new one under runs_dir
    runs_dir: str = "runs"
    safety: str | None = None  # calib/safety.toml by default
    camera_offset_s: float | None = None  # calib/camera.toml's by default
    kernel_filters: bool = False
    realtime: bool = False
    threads: int = 1
    device: str = "cpu"
    max_gap_s: float = 0.25
    # a frame older than this when it is aligned is dropped (the aligner's ``late``)
    max_late_s: float = 0.2
    phase_lock: bool = True  # the commander's grid follows the predictions (commander.py)
    command: tuple[str, ...] = field(default_factory=tuple)


def open_runtime(cfg: RuntimeConfig, *, bus: can.BusABC | None = None,
                 camera: CameraSource | None = None,
                 predictor: Predictor | None = None) -> Runtime:
    """Build (not start) the runtime; a bad input is one line of ConfigError/ModelError/...

    Order: everything that can be checked without side effects first (profile, safety file,
    checkpoint), then the model, then the bus and camera, so a typo fails before a bus opens.
    """
    if cfg.engage not in ENGAGE_MODES:
        raise ConfigError(f"--engage {cfg.engage!r}: expected one of {', '.join(ENGAGE_MODES)}")
    if not cfg.max_gap_s > 0:
        raise ConfigError(f"max gap must be positive, got {cfg.max_gap_s}")
    parse_bus_spec(cfg.bus)  # syntax errors before anything is loaded or opened
    parse_camera_spec(cfg.camera)
    profile = load_profile(cfg.vehicle)
    scheduling = request_realtime(RUNTIME_PRIORITY) if cfg.realtime else "normal"  # before any thread
    safety_cfg = load_safety_config(cfg.safety, auto_engage=cfg.engage == "auto")
    offset = _camera_offset(cfg)
    closers = []
    owned_camera: CameraSource | None = None
    if predictor is None:
        predictor = load_predictor(cfg.checkpoint, cfg.predictor, device=cfg.device,
                                   threads=cfg.threads, engine=cfg.engine)
    try:
        if bus is None:
            bus = open_bus(cfg.bus)
            closers.append(bus.shutdown)
        if camera is None:
            camera = owned_camera = open_camera(cfg.camera)  # Runtime.stop closes it
        folder_path = Path(cfg.out) if cfg.out else new_run_dir(cfg.runs_dir, profile.name)
        folder = RunFolder(folder_path, channel=(profile.channels or ["can0"])[0])
        # the commander checks here that every command it may send can be encoded
        runtime = Runtime(profile, bus, camera, predictor,
                          Safety(safety_cfg, profile.override_torque), folder,
                          camera_offset_s=offset, max_gap_s=cfg.max_gap_s,
                          max_late_s=cfg.max_late_s,
                          kernel_filters=cfg.kernel_filters, phase_lock=cfg.phase_lock)
    except Exception:  # nothing opened here may outlive a failed start
        if owned_camera is not None:
            owned_camera.close()
        for close in closers:
            close()
        raise
    runtime.closers.extend(closers)
    runtime.scheduling = scheduling
    folder.summary_fn = runtime.summary
    folder.write_run_toml(_run_info(cfg, profile, safety_cfg, predictor, offset))
    return runtime


def _camera_offset(cfg: RuntimeConfig) -> float:
    if cfg.camera_offset_s is not None:
        return check_clock_offset(cfg.camera_offset_s, "--camera-offset")
    from ..camera.calib import load_camera_calib

    return load_camera_calib().camera_to_can_offset_s


def _run_info(cfg: RuntimeConfig, profile, safety_cfg, predictor: Predictor,
              offset: float) -> dict:
    ckpt = Path(cfg.checkpoint)
    return {
        "run": {"command": list(cfg.command) or [sys.argv[0]],
                "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                "invehicle": __version__, "python": platform.python_version(),
                "host": f"{platform.machine()} {platform.system()} {platform.release()}"},
        "config": dataclasses.asdict(cfg),
        "vehicle": {"name": profile.name, "description": getattr(profile, "description", ""),
                    "override_torque": profile.override_torque},
        "model": {"checkpoint": str(ckpt.resolve()) if ckpt.is_file() else str(ckpt),
                  "sha256": file_sha256(ckpt) if ckpt.is_file() else None,
                  "predictor": type(predictor).__name__,
                  "engine": "onnx" if hasattr(predictor, "session") else "torch",
                  "onnx": str(getattr(predictor, "path", "")) or None,
                  "receptive_frames": int(getattr(predictor, "receptive_frames", 0)),
                  "feedback_mode": str(getattr(predictor, "feedback_mode", "none")),
                  "input_size": list(getattr(predictor, "input_size", ()))},
        "safety": dataclasses.asdict(safety_cfg),
        "camera": {"spec": cfg.camera, "camera_to_can_offset_s": offset},
    }
