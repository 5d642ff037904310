"""The safety suite run against every vehicle profile with an angle command."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from safety_suite import SafetySuite  # noqa: E402


class TestDbwSafety(SafetySuite):
    """The default drive-by-wire kit with calib/safety.toml."""

    PROFILE = "dbw"
    MAX_ANGLE_DEG = 450.0
    MAX_RATE_DEG_S = 200.0
    MAX_LATERAL_ACCEL = 3.6
    MODEL_OUTPUT_MAX_DEG = 500.0
    WHEELBASE_M = 2.85
    STEERING_RATIO = 14.8
    OVERRIDE_TORQUE = 2.0
    PERIOD_S = 0.020
    STATE_TIMEOUT_S = 0.100
    CAMERA_TIMEOUT_S = 0.150
    PREDICTION_TIMEOUT_S = 0.150
    E2E_FAILURES = 5
    E2E_WINDOW = 50
    E2E_WINDOW_FAILURES = 10
    BUS_ERROR_HOLD_S = 0.5
    RECOVER_HOLD_S = 0.5


class TestDbwTightSafety(SafetySuite):
    """The same kit with a deliberately different configuration (a 100 Hz commander, tight
    limits, other timeouts): the suite must hold for any consistent set of constants."""

    PROFILE = "dbw"
    CONFIG = Path(__file__).parent / "safety_tight.toml"
    MAX_ANGLE_DEG = 90.0
    MAX_RATE_DEG_S = 45.0
    MAX_LATERAL_ACCEL = 2.0
    MODEL_OUTPUT_MAX_DEG = 120.0
    WHEELBASE_M = 2.5
    STEERING_RATIO = 16.0
    OVERRIDE_TORQUE = 2.0
    PERIOD_S = 0.010
    STATE_TIMEOUT_S = 0.050
    CAMERA_TIMEOUT_S = 0.200
    PREDICTION_TIMEOUT_S = 0.120
    E2E_FAILURES = 3
    E2E_WINDOW = 20
    E2E_WINDOW_FAILURES = 6
    BUS_ERROR_HOLD_S = 0.25
    RECOVER_HOLD_S = 0.3


def test_every_angle_command_profile_has_a_suite() -> None:
    """A new vehicle profile with an angle command must get its own subclass above."""
    from invehicle.paths import calib_dir
    from invehicle.vehicle.profile import load_profile

    angle_profiles = set()
    for path in sorted((calib_dir() / "vehicles").glob("*.toml")):
        command = load_profile(path).command
        if command is not None and command.kind == "angle":
            angle_profiles.add(path.stem)
    covered = {cls.PROFILE for cls in SafetySuite.__subclasses__()}
    assert "dbw" in angle_profiles
    assert angle_profiles <= covered, f"no safety suite for {sorted(angle_profiles - covered)}"
