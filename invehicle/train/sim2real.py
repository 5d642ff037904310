"""Sim-to-real: pretrain Deep Steering on generated drives, fine-tune it on HMB_3's training part.

    nice python -m invehicle.train.sim2real [--seeds 3001-3016] [--minutes 5] [--jobs 2]

HMB_3 gives 2,161 training frames; the synthetic world renders as many labelled frames as the
CPU allows. The generated camera is already the Udacity car's where that is cheap
(calib/camera.toml: 640x480, 60 deg field of view, 1.45 m mount; the bicycle model's steering
ratio is the Lincoln MKZ's 14.8, the car HMB_3 was driven with, so angles share one scale), and
the rest is randomised per seed (roads, roadside zones, lighting keyframes, colours, traffic:
docs/sim.md). The steps:

1. ``invehicle sim generate`` one drive per seed (640x480, human-driven);
2. a Udacity-layout view of each (:func:`udacity_view`): every frame downscaled to 320x240 with
   INTER_AREA at JPEG quality 90, as the shared HMB_3 frames were made, and a labels.csv of the
   steering-wheel angle the car measured at the frame (the human's, as HMB_3's labels are; no
   speed or torque, which HMB_3 lacks, so the pretrained and the HMB_3 networks feed back and
   learn the same fields); and a second view of the same drives through randomised cameras
   (:mod:`.camera_response`: a new exposure, tone curve, saturation, white balance, blur,
   noise and JPEG quality every minute of drive);
3. pretrain the released HMB_3 Deep Steering recipe (cpu preset, heads pooled to 4x8) on each
   set of views, its epoch chosen on held-out ends of the generated drives;
4. on HMB_3's three fixed parts (:data:`~.results.HMB3_PARTS`): the same recipe from scratch
   and fine-tuned from each pretrained network (``train --init``: its weights and output
   statistics), each with its epoch chosen on the validation part; plus the pretrained networks
   unchanged (sim only). All are reported on validation and test: no row is chosen from
   this table, so every test figure is a result.

Writes docs/results.md's ``hmb3_sim_to_real`` section, ``OUT/sim_to_real.json`` and a figure of
the test part's angles.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import logging
import math
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..data.drive import open_drive
from ..data.drives import drive_labels
from ..errors import ConfigError, DataError
from ..model.checkpoint import load_model
from ..paths import project_root, shared_data_dir
from ..sim.sweep import parse_seeds
from .camera_response import ResponseSchedule
from .report import _fmt
from .results import (
    DS_RECIPE,
    HMB3_DS_OVERRIDES,
    HMB3_PARTS,
    Entry,
    Trained,
    _evaluate,
    _figure,
    _train_all,
    _x_zero,
    write_section,
)
from .session import TrainRequest
from .summary import machine

__all__ = ["VIEW_SIZE", "udacity_view", "main"]

log = logging.getLogger(__name__)

VIEW_SIZE = (320, 240)  # the shared HMB_3 frames' size (downscaled from 640x480)
VIEW_QUALITY = 90       # and their JPEG quality (../shared/data/udacity-hmb3/README.md)
_DONE = ".complete"     # written last into a view: a folder without it is an interrupted one

SCRATCH = "from scratch"
FINE_TUNED = "sim-pretrained, fine-tuned"
SIM_ONLY = "sim-pretrained, not fine-tuned"
FINE_TUNED_RC = "sim-pretrained with randomised camera, fine-tuned"
SIM_ONLY_RC = "sim-pretrained with randomised camera, not fine-tuned"
SIM_ROWS = (SIM_ONLY, SIM_ONLY_RC)  # pretrained networks reported as they are (no HMB_3 time)


def udacity_view(drive: Path, out: Path, *, size: tuple[int, int] = VIEW_SIZE,
                 quality: int = VIEW_QUALITY, camera_seed: int | None = None) -> int:
    """Write ``drive`` as a Udacity-layout folder ``out`` (frames/<ns>.jpg, labels.csv of
    frame_id and steering_angle); returns the frames written.

    ``camera_seed``: pass every frame, after the downscale, through a randomised camera
    (:class:`~.camera_response.ResponseSchedule`, a new response per minute of drive, each
    with its own JPEG quality instead of ``quality``); the responses go to camera.json.

    Frames whose capture has no measured angle yet (the first CAN value comes after them) are
    left out and counted in the log: the Udacity loader then starts the sequence later. ``out``
    must be new (or an interrupted earlier view of this function, which it replaces): nothing
    the function did not write is overwritten.
    """
    if out.exists():
        if not (out / _DONE).is_file() and any(out.iterdir()):  # a view is renamed in whole
            raise ConfigError(f"{out}: exists and is not a view this command wrote")
        shutil.rmtree(out)
    src = open_drive(drive)
    times = np.asarray(src.frame_times_ns(), np.int64)
    if not len(times):
        raise DataError(f"{drive}: frames/ holds no <capture_ns>.jpg")
    angles = drive_labels(drive, times)[:, 2]
    keep = np.isfinite(angles)
    if not keep.any():
        raise DataError(f"{drive}: no frame has a measured steering angle")
    if (~keep).sum():
        log.info("%s: %d of %d frames have no measured angle yet and are left out", drive,
                 int((~keep).sum()), len(times))
    tmp = out.with_name(f".tmp-{out.name}")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "frames").mkdir(parents=True)
    schedule = None if camera_seed is None else ResponseSchedule(camera_seed, int(times[0]))
    rows = []
    for t, angle in tqdm(zip(times[keep], angles[keep], strict=True), total=int(keep.sum()),
                         desc=f"view {drive.name}", unit="frame", leave=False):
        image = cv2.imread(str(src.frame_path(int(t))), cv2.IMREAD_COLOR)
        if image is None:
            raise DataError(f"{src.frame_path(int(t))}: unreadable frame")
        small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        q = quality
        if schedule is not None:
            small, q = schedule.apply(small, int(t))
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, q])
        if not ok:
            raise DataError(f"{drive}: JPEG encoding failed for frame {int(t)}")
        (tmp / "frames" / f"{int(t)}.jpg").write_bytes(jpeg.tobytes())
        rows.append((int(t), repr(float(angle))))
    with (tmp / "labels.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["frame_id", "steering_angle"])
        writer.writerows(rows)
    if schedule is not None:
        (tmp / "camera.json").write_text(json.dumps(
            {"seed": camera_seed, "stretch_s": schedule.stretch_ns / 1e9,
             "responses": schedule.used()}, indent=1) + "\n")
    (tmp / _DONE).write_text(f"{drive}\n")
    tmp.rename(out)
    return len(rows)


def _generate(seeds: list[int], minutes: float, out: Path, jobs: int, reuse: bool) -> list[Path]:
    """One human-driven drive per seed, through the product's own command."""
    drives = []
    for seed in seeds:
        drive = out / "drives" / f"seed_{seed}"
        if reuse and (drive / "pose.csv").is_file() and (drive / "contact_sheet.png").is_file():
            drives.append(drive)
            continue
        if drive.exists():
            shutil.rmtree(drive)  # an interrupted drive of this command
        cmd = [sys.executable, "-m", "invehicle.cli", "sim", "generate", "-o", str(drive),
               "--minutes", f"{minutes:g}", "--seed", str(seed), "--jobs", str(jobs), "-q"]
        subprocess.run(cmd, check=True)
        drives.append(drive)
    return drives


def _views(drives: list[Path], seeds: list[int], out: Path, reuse: bool,
           randomised: bool) -> list[Path]:
    """The Udacity-layout views of the drives: as rendered, or (``randomised``) through a
    camera drawn from the drive's seed (camera_response)."""
    views = []
    for drive, seed in zip(drives, seeds, strict=True):
        view = out / ("views_randomised_camera" if randomised else "views") / drive.name
        if not (reuse and (view / _DONE).is_file()):
            n = udacity_view(drive, view, camera_seed=seed if randomised else None)
            log.info("%s: %d frames at %dx%d", view, n, *VIEW_SIZE)
        views.append(view)
    return views


def _sim_only(pretrained: Trained, name: str) -> Trained:
    """The pretrained network as it is, as a row of the HMB_3 table (no HMB_3 frame trained it)."""
    return replace(pretrained, entry=Entry(name, overrides=HMB3_DS_OVERRIDES))


def _pretrain(view_sets: dict[str, list[Path]], out: Path, epochs: int, jobs: int,
              reuse: bool) -> list[Trained]:
    """The released HMB_3 recipe on each set of generated views (name -> views), side by side
    in ``jobs`` processes, each epoch chosen on the views' held-out ends."""
    sim = TrainRequest(data=[], out=out, val_fraction=0.1, overrides=dict(HMB3_DS_OVERRIDES))
    entries = [Entry(name, recipe=replace(DS_RECIPE, epochs=epochs), overrides=HMB3_DS_OVERRIDES,
                     request={"data": [f"udacity:{v}" for v in views]})
               for name, views in view_sets.items()]
    return _train_all(entries, sim, out, None, jobs, reuse)


def _table(val_rows, test_rows, trained: dict[str, Trained]) -> list[str]:
    val = {r.name: r.rmse for r in val_rows}
    test = {r.name: r.rmse for r in test_rows}
    val_x, test_x = _x_zero(val_rows), _x_zero(test_rows)
    lines = ["| model | HMB_3 frames trained on | test RMSE (rad) | test x Zero | "
             "validation RMSE (rad) | validation x Zero | best epoch | train time |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    what = {SCRATCH: "training part", FINE_TUNED: "training part, after the generated drives",
            SIM_ONLY: "none (generated drives only)",
            FINE_TUNED_RC: "training part, after the generated drives with randomised camera",
            SIM_ONLY_RC: "none (generated drives with randomised camera only)"}
    for r in test_rows:
        t = trained.get(r.name)
        epoch = f"{t.summary['best_epoch']}/{t.summary['epochs']}" if t else ""
        seconds = f"{t.seconds / 60:.1f} min" if t and r.name not in SIM_ROWS else ""
        lines.append(f"| {r.name} | {what.get(r.name, 'baseline, not trained')} | "
                     f"{_fmt(test[r.name])} | {test_x.get(r.name, '')} | "
                     f"{_fmt(val.get(r.name))} | {val_x.get(r.name, '')} | {epoch} | {seconds} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m invehicle.train.sim2real",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=shared_data_dir() / "udacity-hmb3")
    p.add_argument("--seeds", default="3001-3016", help="generated drives (default 3001-3016)")
    p.add_argument("--minutes", type=float, default=5.0, help="length of each drive")
    p.add_argument("--pretrain-epochs", type=int, default=5)
    p.add_argument("--epochs", type=int, help="override the HMB_3 runs' epochs (smoke runs)")
    p.add_argument("--out", type=Path, default=project_root() / "runs" / "sim2real")
    p.add_argument("--doc", type=Path, default=project_root() / "docs" / "results.md")
    p.add_argument("--jobs", type=int, default=2, help="render and train in parallel")
    p.add_argument("--reuse", action="store_true",
                   help="keep the drives, views and trainings already in OUT")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        seeds = parse_seeds(args.seeds)
        if not (0.02 <= args.minutes <= 600 and args.pretrain_epochs >= 1 and args.jobs >= 1
                and (args.epochs is None or args.epochs >= 1)):
            raise ConfigError("sim2real: --minutes 0.02-600, --pretrain-epochs, --epochs and "
                              "--jobs at least 1")
        if not (args.data / "labels.csv").is_file():
            raise ConfigError(f"sim2real: {args.data}: no labels.csv (the shared HMB_3 frames)")
        given = sys.argv[1:] if argv is None else argv
        command = " ".join(["nice python -m invehicle.train.sim2real",
                            shlex.join([a for a in given if a != "--reuse"])]).rstrip()
        start = time.monotonic()
        drives = _generate(seeds, args.minutes, args.out, args.jobs, args.reuse)
        views = _views(drives, seeds, args.out, args.reuse, randomised=False)
        views_rc = _views(drives, seeds, args.out, args.reuse, randomised=True)
        prepared = time.monotonic() - start
        pretrained, pretrained_rc = _pretrain(
            {"pretrain": views, "pretrain randomised camera": views_rc}, args.out,
            args.pretrain_epochs, args.jobs, args.reuse)
        hmb3 = TrainRequest(data=[f"udacity:{args.data}"], out=args.out,
                            val_fraction=HMB3_PARTS[1], test_fraction=HMB3_PARTS[2])
        entries = [Entry(SCRATCH, overrides=HMB3_DS_OVERRIDES),
                   Entry(FINE_TUNED, overrides=HMB3_DS_OVERRIDES,
                         request={"init": pretrained.ckpt}),
                   Entry(FINE_TUNED_RC, overrides=HMB3_DS_OVERRIDES,
                         request={"init": pretrained_rc.ckpt})]
        runs = _train_all(entries, hmb3, args.out / "hmb3", args.epochs, args.jobs, args.reuse)
    except (ConfigError, DataError, subprocess.CalledProcessError) as exc:
        sys.stderr.write(f"sim2real: {exc}\n")
        return 2
    rows = [*runs, _sim_only(pretrained, SIM_ONLY), _sim_only(pretrained_rc, SIM_ONLY_RC)]
    val_rows = _evaluate(rows, [], hmb3, True, "val")[0]
    test_rows, preds, seqs = _evaluate(rows, [], hmb3, True, "test")
    frames = pretrained.summary["train_frames"]
    model, _ = load_model(pretrained.ckpt)
    params = sum(q.numel() for q in model.parameters())
    figure = _figure(args.doc.parent / "hmb3_sim_to_real.png", preds, seqs,
                     [SCRATCH, FINE_TUNED, FINE_TUNED_RC],
                     "HMB_3 test part: from scratch vs sim-pretrained")
    test = {r.name: r.rmse for r in test_rows}
    val = {r.name: r.rmse for r in val_rows}
    verdicts = [f"{'ahead' if val[n] < val[SCRATCH] else 'behind'} with {what} camera "
                f"({_fmt(val[n])} against {_fmt(val[SCRATCH])} from scratch; on test "
                f"{_fmt(test[n])} against {_fmt(test[SCRATCH])})"
                for n, what in ((FINE_TUNED, "the rendered"), (FINE_TUNED_RC, "a randomised"))]
    lines = ["## HMB_3: sim-to-real pretraining", "",
             f"Made {_dt.date.today().isoformat()} on {machine()} (no GPU), under nice, by:", "",
             "```sh", command, "```", "",
             f"Pretraining: {len(seeds)} generated drives of {args.minutes:g} min (seeds "
             f"{args.seeds}, 640x480 rendered, downscaled to 320x240 like the shared frames), "
             f"{frames:,} training frames labelled with the angle the simulated human steered; "
             f"the released HMB_3 recipe (cpu preset, heads pooled to 4x8, {params / 1e6:.2f}M "
             f"parameters), {args.pretrain_epochs} epochs, best epoch "
             f"{pretrained.summary['best_epoch']} on held-out ends of the drives, "
             f"{pretrained.seconds / 60:.1f} min (rendering and views "
             f"{prepared / 60:.1f} min). The randomised-camera pretraining is the same, on the "
             "same drives, each minute of drive through a camera response drawn from its seed "
             "(exposure, gamma, contrast, saturation, white balance, blur, read noise, JPEG "
             "quality: invehicle/train/camera_response.py, views_randomised_camera/*/camera.json"
             f"); best epoch {pretrained_rc.summary['best_epoch']}, "
             f"{pretrained_rc.seconds / 60:.1f} min ({args.jobs} at a time, one torch thread "
             "each when more than one). Then HMB3_PARTS as in the tables above: the training "
             "part trains (from the pretrained weights, or from scratch), the validation part "
             "chooses each run's epoch, the test part reports. No row is chosen from this "
             "table, so every test figure is a result.", "",
             *_table(val_rows, test_rows, {t.entry.name: t for t in rows}), "",
             f"On validation, pretraining is {verdicts[0]}; {verdicts[1]}.", "",
             f"![HMB_3 test part: from scratch vs sim-pretrained]({figure.name})", ""]
    write_section(args.doc, "hmb3_sim_to_real", "\n".join(lines))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sim_to_real.json").write_text(json.dumps(
        {"machine": machine(), "date": _dt.date.today().isoformat(), "command": command,
         "seeds": seeds, "minutes": args.minutes, "pretrain_frames": frames,
         "pretrain_best_epoch": pretrained.summary["best_epoch"],
         "pretrain_val_rmse": pretrained.summary["best_val_rmse"],
         "pretrain_randomised_camera_best_epoch": pretrained_rc.summary["best_epoch"],
         "pretrain_randomised_camera_val_rmse": pretrained_rc.summary["best_val_rmse"],
         "validation": val, "test": test,
         "best_epoch": {t.entry.name: t.summary["best_epoch"] for t in runs}},
        indent=2, allow_nan=False, default=lambda v: None) + "\n")
    sys.stdout.write("\n".join(lines) + "\n")
    names = (SCRATCH, FINE_TUNED, SIM_ONLY, FINE_TUNED_RC, SIM_ONLY_RC)
    return 0 if all(math.isfinite(test[n]) for n in names) else 1


if __name__ == "__main__":
    sys.exit(main())
