"""The files the CLI fuzz cases start from, and the makers that spoil them.

``build_world(root)`` writes good inputs once per session: a candump log, two checkpoints (a
tiny Deep Steering and a PilotNet), a Udacity-layout folder, a drive folder, a profile, a
safety file and an INVEHICLE_HOME tree. Each case names makers (``MAKERS``) that write a
damaged copy into the case's own folder, so a command that wrote to its input could never
spoil the next case.
"""

from __future__ import annotations

import gzip
import shutil
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from invehicle.camera.calib import load_camera_calib
from invehicle.data.drive import write_drive_toml
from invehicle.model.checkpoint import save_checkpoint, weights_sha256
from invehicle.model.config import preset
from invehicle.model.deep_steering import DeepSteering
from invehicle.model.norm import Normaliser
from invehicle.model.pilotnet import PilotNet
from invehicle.paths import project_root

T0 = 1_700_000_000_000_000_000  # capture times of the frames, ns
N_FRAMES = 30
TINY = dict(width=48, height=32, crop_top=0.25, layers=((4, 3, 8, 4), (6, 2, 3, 2), (8, 2, 3, 1)),
            convlstm_channels=4, feature_dim=16, lstm_hidden=8)


@dataclass(frozen=True)
class World:
    root: Path

    @property
    def log(self) -> Path:
        return self.root / "good.log"

    @property
    def ckpt(self) -> Path:
        return self.root / "tiny.pt"

    @property
    def pilot(self) -> Path:
        return self.root / "pilot.pt"

    @property
    def udacity(self) -> Path:
        return self.root / "udacity"

    @property
    def drive(self) -> Path:
        return self.root / "drive"

    @property
    def home(self) -> Path:
        return self.root / "home"

    def mapping(self) -> dict[str, str]:
        return {"world": str(self.root), "log": str(self.log), "ckpt": str(self.ckpt),
                "pilot": str(self.pilot), "udacity": str(self.udacity),
                "drive": str(self.drive)}


def _jpeg(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    ok, buf = cv2.imencode(".jpg", rng.integers(0, 256, (60, 80, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


# SteerReport1 frames of the dbw kit with their CRC and counter (angle k deg): a log that
# `invehicle decode` accepts (a log from which nothing is accepted is an error)
_GOOD_FRAMES = ("00000080001003BF", "0A000080001043C4", "1400008000108349", "1E0000800010C332",
                "2800008000100302", "32000080001043C0", "3C000080001083F4", "460000800010C387",
                "50000080001003D8", "5A000080001043A3")


def _good_log() -> str:
    return "".join(f"({100 + k * 0.01:.6f}) can0 100#{data}\n"
                   for k, data in enumerate(_GOOD_FRAMES))


N_DRIVE_FRAMES = 20


def _drive_can_log(path: Path) -> None:
    """SteerReport1 at 100 Hz and VehicleVelocity at 50 Hz around the drive's frames, through
    the project's encoder (valid CRCs and counters) and python-can's candump writer."""
    from invehicle.bus.codec import FrameEncoder
    from invehicle.bus.logio import log_writer
    from invehicle.sim.busframes import KitStatus, steer_report, vehicle_velocity
    from invehicle.vehicle.profile import load_profile

    encoder = FrameEncoder(load_profile("dbw").codec(), channel="can0")
    writer = log_writer(path)
    t0 = T0 / 1e9 - 0.2
    for k in range(150):
        t = t0 + k * 0.01
        writer.on_message_received(encoder.frame(
            "SteerReport1", steer_report(10.0 * np.sin(k / 20), 0.5, KitStatus()), t))
        if k % 2 == 0:
            writer.on_message_received(encoder.frame("VehicleVelocity", vehicle_velocity(10.0),
                                                     t))
    writer.stop()


def build_world(root: Path) -> World:
    world = World(root)
    root.mkdir(parents=True, exist_ok=True)
    world.log.write_text(_good_log())
    torch.manual_seed(0)
    model = DeepSteering(preset("cpu", **TINY))
    norm = Normaliser((0.0, 0.0, 0.01), (1.0, 1.0, 0.2), (False, False, True))
    model.feedback_mask.copy_(norm.tensors()[2])
    save_checkpoint(world.ckpt, model, norm, provenance={"test": "fuzz"})
    save_checkpoint(world.pilot, PilotNet(), norm)
    frames = world.udacity / "frames"
    frames.mkdir(parents=True)
    rows = ["frame_id,steering_angle"]
    for k in range(N_FRAMES):
        (frames / f"{T0 + k * 50_000_000}.jpg").write_bytes(_jpeg(k))
        rows.append(f"{T0 + k * 50_000_000},{0.01 * k!r}")
    (world.udacity / "labels.csv").write_text("\n".join(rows) + "\n")
    (world.drive / "frames").mkdir(parents=True)
    write_drive_toml(world.drive, vehicle="dbw", calib=load_camera_calib(), source="fuzz")
    _drive_can_log(world.drive / "can.log")
    for k in range(N_DRIVE_FRAMES):
        (world.drive / "frames" / f"{T0 + k * 50_000_000}.jpg").write_bytes(_jpeg(k))
    home = world.home
    home.mkdir()
    (home / "dbc").symlink_to(project_root() / "dbc")
    shutil.copytree(project_root() / "calib", home / "calib")
    return world


# -- makers: (case folder, world, target path) -> writes a bad input at target ---------------
Maker = Callable[[Path, World, Path], None]


def _write(data: bytes | str) -> Maker:
    def make(_tmp: Path, _world: World, target: Path) -> None:
        target.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            target.write_text(data)
        else:
            target.write_bytes(data)
    return make


def _copy(attr: str) -> Maker:
    def make(_tmp: Path, world: World, target: Path) -> None:
        source = getattr(world, attr)
        if source.is_dir():
            shutil.copytree(source, target, symlinks=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)
    return make


def _hardlink(attr: str, source_name: str) -> Maker:
    """A copy of the world's file as ``source_name`` and ``target`` as a hard link to it."""
    def make(_tmp: Path, world: World, target: Path) -> None:
        source = target.with_name(source_name)
        shutil.copyfile(getattr(world, attr), source)
        target.hardlink_to(source)
    return make


def _mkdir(_tmp: Path, _world: World, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)


def _nonempty_dir(_tmp: Path, _world: World, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    (target / "transitions.jsonl").write_text('{"earlier": "run"}\n')


RANDOM = np.random.default_rng(1234).integers(0, 256, 4096, dtype=np.uint8).tobytes()


# -- checkpoints --------------------------------------------------------------------------------
def _payload(world: World, which: str = "ckpt") -> dict:
    return torch.load(getattr(world, which), weights_only=True)


def _save(payload: dict, target: Path, rehash: bool) -> None:
    if rehash:
        payload["weights_sha256"] = weights_sha256(payload["state_dict"])
    torch.save(payload, target)


def _ckpt_edit(edit: Callable[[dict], None], rehash: bool = True, which: str = "ckpt") -> Maker:
    def make(_tmp: Path, world: World, target: Path) -> None:
        payload = _payload(world, which)
        edit(payload)
        _save(payload, target, rehash)
    return make


def _first_weight(payload: dict) -> torch.Tensor:
    return next(v for k, v in payload["state_dict"].items() if k.endswith(".weight"))


def _set_norm(key: str, index: int, value: float) -> Callable[[dict], None]:
    def edit(payload: dict) -> None:
        payload["norm"][key][index] = value
    return edit


def _flip_tensor_bytes(_tmp: Path, world: World, target: Path) -> None:
    """256 flipped bytes inside the largest tensor record (the zip stays readable)."""
    data = bytearray(world.ckpt.read_bytes())
    with zipfile.ZipFile(world.ckpt) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    # local file header: 30 bytes, the name, then an extra field whose length is at byte 28
    extra = int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")
    start = info.header_offset + 30 + len(info.filename.encode()) + extra + info.file_size // 4
    for k in range(start, start + 256):
        data[k] ^= 0xFF
    target.write_bytes(bytes(data))


def _flip_middle(_tmp: Path, world: World, target: Path) -> None:
    data = bytearray(world.pilot.read_bytes())
    mid = len(data) // 2
    for k in range(mid, mid + 256):
        data[k] ^= 0x5A
    target.write_bytes(bytes(data))


def _truncate(attr: str, keep: float | int) -> Maker:
    def make(_tmp: Path, world: World, target: Path) -> None:
        data = getattr(world, attr).read_bytes()
        n = int(len(data) * keep) if isinstance(keep, float) else keep
        target.write_bytes(data[:n])
    return make


class _Evil:
    """Unpickling this would run a shell command (weights_only loading must refuse it)."""

    def __reduce__(self):
        import os
        return (os.system, ("touch PWNED",))


def _evil(_tmp: Path, _world: World, target: Path) -> None:
    torch.save({"format": "invehicle-model", "version": 1, "payload": _Evil()}, target)


def _foreign(_tmp: Path, _world: World, target: Path) -> None:
    torch.save({"model": torch.zeros(3)}, target)


def _nan_all(payload: dict) -> None:
    for v in payload["state_dict"].values():
        if v.is_floating_point():
            v.fill_(float("nan"))


CHECKPOINTS: dict[str, Maker] = {
    "flipped_tensor_bytes": _flip_tensor_bytes,
    "flipped_256_bytes": _flip_middle,
    "nan_weight_rehashed": _ckpt_edit(lambda p: _first_weight(p).view(-1).__setitem__(
        0, float("nan"))),
    "nan_weight_stale_hash": _ckpt_edit(lambda p: _first_weight(p).view(-1).__setitem__(
        0, float("nan")), rehash=False),
    "all_nan_weights": _ckpt_edit(_nan_all),
    "inf_weight": _ckpt_edit(lambda p: _first_weight(p).view(-1).__setitem__(0, float("inf"))),
    "nan_mean": _ckpt_edit(_set_norm("mean", 2, float("nan"))),
    "inf_mean": _ckpt_edit(_set_norm("mean", 0, float("inf"))),
    "nan_std": _ckpt_edit(_set_norm("std", 2, float("nan"))),
    "inf_std": _ckpt_edit(_set_norm("std", 2, float("inf"))),
    "zero_std": _ckpt_edit(_set_norm("std", 2, 0.0)),
    "negative_std": _ckpt_edit(_set_norm("std", 1, -1.0)),
    "no_hash": _ckpt_edit(lambda p: p.pop("weights_sha256"), rehash=False),
    "wrong_hash": _ckpt_edit(lambda p: p.__setitem__("weights_sha256", "0" * 64),
                             rehash=False),
    "weights_swapped": _ckpt_edit(lambda p: _first_weight(p).mul_(-1.0), rehash=False),
    "config_mismatch": _ckpt_edit(lambda p: p["config"].__setitem__("lstm_hidden", 12)),
    "nan_crop_pilotnet": _ckpt_edit(lambda p: p["config"].__setitem__("crop_top",
                                                                       float("nan")),
                                    which="pilot"),
    "nan_crop": _ckpt_edit(lambda p: p["config"].__setitem__("crop_top", float("nan"))),
    "future_version": _ckpt_edit(lambda p: p.__setitem__("version", 99)),
    "unknown_kind": _ckpt_edit(lambda p: p.__setitem__("kind", "telepathic")),
    "no_state_dict": _ckpt_edit(lambda p: p.__setitem__("state_dict", {}), rehash=False),
    "truncated_half": _truncate("ckpt", 0.5),
    "truncated_100_bytes": _truncate("ckpt", 100),
    "empty": _write(b""),
    "garbage": _write(RANDOM),
    "text": _write("hello\n"),
    "foreign_torch_file": _foreign,
    "pickled_code": _evil,
    "directory": _mkdir,
}


# -- images and label sets (a copy of the world's udacity folder, then damaged) --------------
def _udacity(edit: Callable[[Path], None]) -> Maker:
    def make(_tmp: Path, world: World, target: Path) -> None:
        shutil.copytree(world.udacity, target)
        edit(target)
    return make


def _labels(text: str) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        (root / "labels.csv").write_text(text)
    return edit


def _label_rows(bad: dict[int, str], header: str = "frame_id,steering_angle") -> str:
    rows = [header]
    for k in range(N_FRAMES):
        rows.append(f"{T0 + k * 50_000_000},{bad.get(k, repr(0.01 * k))}")
    return "\n".join(rows) + "\n"


def _frames(indices: range | list[int], how: str) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        paths = sorted((root / "frames").glob("*.jpg"))
        for i in indices:
            data = paths[i].read_bytes()
            paths[i].write_bytes(data[:len(data) // 2] if how == "truncate" else RANDOM[:500])
    return edit


def _rm(name: str) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        path = root / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    return edit


def _drive(edit: Callable[[Path], None]) -> Maker:
    def make(_tmp: Path, world: World, target: Path) -> None:
        shutil.copytree(world.drive, target)
        edit(target)
    return make


def _drive_toml(old: str, new: str) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        path = root / "drive.toml"
        text = path.read_text()
        assert old in text, old
        path.write_text(text.replace(old, new, 1))
    return edit


def _write_in(name: str, data: bytes | str) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        path = root / name
        path.write_bytes(data) if isinstance(data, bytes) else path.write_text(data)
    return edit


UDACITY: dict[str, Maker] = {
    "one_angle_1e308": _udacity(_labels(_label_rows({3: "1e308"}))),
    "all_angles_1e308": _udacity(_labels(_label_rows({k: "1e308" for k in range(N_FRAMES)}))),
    "angle_inf_rows": _udacity(_labels(_label_rows({k: "inf" for k in range(0, N_FRAMES, 2)}))),
    "angle_nan_all": _udacity(_labels(_label_rows({k: "nan" for k in range(N_FRAMES)}))),
    "angle_100_rad": _udacity(_labels(_label_rows({5: "100.0"}))),
    "speed_1e308": _udacity(_labels("frame_id,steering_angle,speed\n" + "".join(
        f"{T0 + k * 50_000_000},0.0,{'1e308' if k == 2 else '5.0'}\n" for k in range(N_FRAMES)))),
    "labels_garbage": _udacity(_write_in("labels.csv", RANDOM)),
    "labels_empty": _udacity(_labels("")),
    "labels_header_only": _udacity(_labels("frame_id,steering_angle\n")),
    "labels_no_angle_column": _udacity(_labels("frame_id,speed\n1,2\n")),
    "labels_truncated": _udacity(_labels("frame_i")),
    "labels_missing": _udacity(_rm("labels.csv")),
    "frame_id_overflow": _udacity(_labels(_label_rows({}).replace(
        f"{T0 + 4 * 50_000_000},", "1" + "0" * 30 + ",", 1))),
    "frame_ids_not_numbers": _udacity(_labels(_label_rows({}).replace("17", "x7"))),
    "no_frames_folder": _udacity(_rm("frames")),
    "all_frames_truncated": _udacity(_frames(range(N_FRAMES), "truncate")),
    "two_frames_truncated": _udacity(_frames([7, 19], "truncate")),
    "all_frames_garbage": _udacity(_frames(range(N_FRAMES), "garbage")),
    "one_frame_garbage": _udacity(_frames([4], "garbage")),
}

DRIVES: dict[str, Maker] = {
    "drive_toml_garbage": _drive(_write_in("drive.toml", RANDOM)),
    "drive_toml_empty": _drive(_write_in("drive.toml", "")),
    "drive_format_2": _drive(_drive_toml("format = 1", "format = 2")),
    "drive_unknown_vehicle": _drive(_drive_toml('vehicle = "dbw"', 'vehicle = "lincoln"')),
    "drive_nan_offset": _drive(_drive_toml("camera_to_can_offset_s = 0.0",
                                           "camera_to_can_offset_s = nan")),
    "drive_no_can_log": _drive(_rm("can.log")),
    "drive_can_log_garbage": _drive(_write_in("can.log", RANDOM)),
    "drive_no_frames": _drive(lambda root: [p.unlink() for p in (root / "frames").iterdir()]),
    "drive_frames_truncated": _drive(_frames(range(N_DRIVE_FRAMES), "truncate")),
    "drive_one_frame_truncated": _drive(_frames([9], "truncate")),
    "drive_can_log_empty": _drive(_write_in("can.log", "")),
    "drive_can_log_other_bus": _drive(_write_in("can.log", _good_log())),
}


# -- CAN logs -----------------------------------------------------------------------------------
LOG_CONTENTS: dict[str, bytes] = {
    "random_bytes": RANDOM,
    "nul_bytes": b"\x00" * 2048,
    "text_lines": b"hello world, this is not a CAN log\n" * 20,
    "empty": b"",
    "cut_first_line": _good_log().encode()[:6],
    "json": b'{"frames": [1, 2, 3]}\n',
}
LOG_SUFFIXES = (".log", ".asc", ".trc", ".csv", ".blf", ".log.gz")


def log_file(content: str, suffix: str) -> Maker:
    data = LOG_CONTENTS[content]
    if suffix.endswith(".gz") and content != "random_bytes":
        data = gzip.compress(data)
    return _write(data)


def far_future_log() -> Maker:
    return _write("(100.000000) can0 100#00\n(2000000000.000000) can0 100#01\n"
                  "(100.020000) can0 100#02\n")


def nan_time_csv() -> Maker:
    return _write("timestamp,arbitration_id,extended,remote,error,dlc,data\n"
                  "100.0,0x100,0,0,0,1,AA==\nnan,0x100,0,0,0,1,AA==\n")


# -- profiles, safety files, camera calibrations ----------------------------------------------
def _text_edit(source: Path, old: str, new: str) -> Maker:
    def make(_tmp: Path, _world: World, target: Path) -> None:
        text = source.read_text()
        assert old in text, (source, old)
        target.write_text(text.replace(old, new, 1))
    return make


DBW = project_root() / "calib" / "vehicles" / "dbw.toml"
SAFETY = project_root() / "calib" / "safety.toml"


def profile_maker(old: str, new: str) -> Maker:
    return _text_edit(DBW, old, new.replace("{dbc}", str(project_root() / "dbc" / "dbw.dbc")))


def safety_maker(old: str, new: str) -> Maker:
    return _text_edit(SAFETY, old, new)


def home_camera(old: str, new: str) -> Maker:
    """A copy of the world's INVEHICLE_HOME with calib/camera.toml edited."""
    def make(_tmp: Path, world: World, target: Path) -> None:
        shutil.copytree(world.home, target, symlinks=True)
        camera = target / "calib" / "camera.toml"
        text = camera.read_text()
        assert old in text, old
        camera.write_text(text.replace(old, new, 1))
    return make


BASIC: dict[str, Maker] = {
    "copy:log": _copy("log"),
    "copy:ckpt": _copy("ckpt"),
    "copy:udacity": _copy("udacity"),
    "hardlink:log": _hardlink("log", "in.log"),
    "hardlink:ckpt": _hardlink("ckpt", "m.pt"),
    "dir": _mkdir,
    "nonempty_dir": _nonempty_dir,
    "file": _write("an earlier result\n"),
    "far_future_log": far_future_log(),
    "nan_time_csv": nan_time_csv(),
}
