"""Randomised camera responses (invehicle/train/camera_response.py) on a real HMB_3 frame."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from invehicle.paths import project_root
from invehicle.train.camera_response import RANGES, CameraResponse, ResponseSchedule
from invehicle.train.results import HMB3_PARTS


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    """A real 320x240 frame when the shared data is there, else a rendered-looking ramp."""
    from invehicle.paths import shared_data_dir

    frames = sorted((shared_data_dir() / "udacity-hmb3" / "frames").glob("*.jpg"))
    if frames:
        image = cv2.imread(str(frames[len(frames) // 2]))
        assert image is not None
        return image
    ramp = np.tile(np.linspace(0, 255, 320, dtype=np.uint8), (240, 1))
    return np.stack([ramp, ramp[::-1], np.full_like(ramp, 90)], axis=2)


def test_the_neutral_camera_changes_nothing(frame: np.ndarray) -> None:
    out = CameraResponse().apply(frame, np.random.default_rng(0))
    assert np.array_equal(out, frame)


def test_draws_stay_in_their_ranges_and_repeat_for_a_seed() -> None:
    draws = [CameraResponse.draw(np.random.default_rng([5, k])) for k in range(200)]
    for name, (lo, hi) in RANGES.items():
        values = [getattr(d, name) for d in draws]
        assert lo <= min(values) and max(values) <= hi
        assert max(values) - min(values) > 0.5 * (hi - lo)  # the range is really used
    assert CameraResponse.draw(np.random.default_rng([5, 3])) == draws[3]


def test_tone_tables_are_monotonic_and_follow_exposure(frame: np.ndarray) -> None:
    dark = CameraResponse(exposure=0.85, gamma=1.4)
    bright = CameraResponse(exposure=1.2, gamma=0.85)
    for resp in (dark, bright, CameraResponse(contrast=1.4, blue_gain=1.12, red_gain=0.9)):
        lut = resp.tables()[0].astype(int)
        assert (np.diff(lut, axis=0) >= 0).all()
    rng = np.random.default_rng(0)
    assert dark.apply(frame, rng).mean() < frame.mean() < bright.apply(frame, rng).mean()


def test_saturation_and_white_balance_act_on_colour(frame: np.ndarray) -> None:
    rng = np.random.default_rng(0)

    def sat(img: np.ndarray) -> float:
        return float(cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 1].mean())

    assert sat(CameraResponse(saturation=0.7).apply(frame, rng)) < sat(frame)
    assert sat(CameraResponse(saturation=1.3).apply(frame, rng)) > sat(frame)
    warm = CameraResponse(red_gain=1.1, blue_gain=0.9).apply(frame, rng)
    assert warm[..., 2].mean() > frame[..., 2].mean() and warm[..., 0].mean() < frame[..., 0].mean()


def test_blur_and_noise(frame: np.ndarray) -> None:
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    blurred = cv2.cvtColor(CameraResponse(blur_sigma=0.9).apply(frame, None), cv2.COLOR_BGR2GRAY)
    assert cv2.Laplacian(blurred, cv2.CV_32F).std() < cv2.Laplacian(grey, cv2.CV_32F).std()
    noisy = CameraResponse(noise_sigma=3.0).apply(frame, np.random.default_rng(1))
    diff = noisy.astype(int) - frame.astype(int)
    assert 2.0 < diff[(frame > 20) & (frame < 235)].std() < 4.0


def test_the_schedule_changes_camera_per_stretch_and_repeats(frame: np.ndarray) -> None:
    start = 1_000_000_000_000
    a, b = ResponseSchedule(7, start), ResponseSchedule(7, start)
    t1, t2, t3 = start + 5 * 10**9, start + 59 * 10**9, start + 61 * 10**9
    assert a.response(t1)[0] == a.response(t2)[0] != a.response(t3)[0]
    img1, q1 = a.apply(frame, t1)
    img2, q2 = b.apply(frame, t1)  # a second schedule of the seed: byte-identical
    assert np.array_equal(img1, img2) and q1 == q2 and 70 <= q1 <= 95
    assert not np.array_equal(a.apply(frame, t1 + 50_000_000)[0], img1) or \
        a.response(t1)[0].noise_sigma == 0.0  # the noise is per frame
    assert len(a.used()) == 2 and ResponseSchedule(8, start).response(t1)[0] != a.response(t1)[0]
    with pytest.raises(ValueError, match="stretch_s"):
        ResponseSchedule(7, start, stretch_s=0)


def test_noise_without_a_generator_is_refused(frame: np.ndarray) -> None:
    with pytest.raises(ValueError, match="generator"):
        CameraResponse(noise_sigma=1.0).apply(frame, None)


@pytest.mark.data
def test_the_stats_tool_compares_the_real_training_part(hmb3_dir: Path, tmp_path: Path) -> None:
    """tools/camera_stats.py: HMB_3's training part only, the views, and their randomised
    copies; a JSON it writes new and never over a file it did not create."""
    view = tmp_path / "view"
    (view / "frames").mkdir(parents=True)
    for k, src in enumerate(sorted((hmb3_dir / "frames").glob("*.jpg"))[-40:]):
        flat = cv2.imread(str(src)) // 2 + 60  # a duller camera than the real one
        cv2.imwrite(str(view / "frames" / f"{1000 + k}.jpg"), flat)
    tool = project_root() / "tools" / "camera_stats.py"
    out = tmp_path / "stats.json"
    sheet = tmp_path / "sheet.png"
    run = subprocess.run([sys.executable, str(tool), str(view), "--hmb3", str(hmb3_dir),
                          "--json", str(out), "--sheet", str(sheet)], capture_output=True,
                         text=True, check=True)
    assert "| luma |" in run.stdout
    assert cv2.imread(str(sheet)).shape == (3 * 192, 5 * 256, 3)
    record = json.loads(out.read_text())
    n_train = int(len(list((hmb3_dir / "frames").glob("*.jpg"))) * HMB3_PARTS[0])
    assert record["frames"]["HMB_3 training part"] == len(range(0, n_train, 10))
    assert record["frames"]["generated views"] == 4
    stats = record["stats"]
    assert stats["generated views"]["contrast"]["mean"] < stats["HMB_3 training part"][
        "contrast"]["mean"]
    again = subprocess.run([sys.executable, str(tool), str(view), "--hmb3", str(hmb3_dir),
                            "--json", str(out)], capture_output=True, text=True)
    assert again.returncode != 0 and "not overwritten" in again.stderr
    assert json.loads(out.read_text()) == record
