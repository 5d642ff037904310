"""VisualBackProp: geometry of the up-scaling, masks for both models, overlays and video."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from invehicle.cli import main
from invehicle.model.deep_steering import DeepSteering
from invehicle.model.pilotnet import PilotNet
from invehicle.model.saliency import layer_geometry, saliency_for_frame, visual_backprop

from .helpers import tiny_config, write_udacity_dir


def test_one_deep_unit_lights_exactly_its_receptive_field() -> None:
    """Two layers k5 s2 then k3 s1 on 13x13: deep unit (1, 2) sees input rows 2..10, cols 4..12."""
    geometry = [(5, 2), (3, 1)]
    shallow = torch.ones(5, 5)            # (13 - 5) // 2 + 1
    deep = torch.zeros(3, 3)              # 5 - 3 + 1
    deep[1, 2] = 1.0
    mask = visual_backprop([shallow, deep], geometry, (13, 13))
    rows, cols = np.nonzero(mask.numpy())
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (2, 10, 4, 12)
    assert mask.max() == 1.0 and mask.min() == 0.0


def test_masks_have_the_input_size() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    ds = DeepSteering(tiny_config())
    frames = rng.integers(0, 256, (ds.config.receptive_frames, 32, 48, 3), dtype=np.uint8)
    mask = saliency_for_frame(ds, frames)
    assert mask.shape == (32, 48) and 0.0 <= mask.min() and mask.max() <= 1.0
    assert layer_geometry(ds) == [(8, 4), (3, 2), (3, 1)]
    pn = PilotNet()
    mask = saliency_for_frame(pn, rng.integers(0, 256, (1, 66, 200, 3), dtype=np.uint8))
    assert mask.shape == (66, 200) and len(layer_geometry(pn)) == 5


def test_cli_overlays_grid_and_video(tmp_path: Path, tiny_ckpt: Path,
                                     capsys: pytest.CaptureFixture) -> None:
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(20)]
    t0 = 1_479_425_441_182_877_835
    data = write_udacity_dir(tmp_path / "d", images, [t0 + k * 50_000_000 for k in range(20)],
                             [0.0] * 20)
    out = tmp_path / "sal"
    assert main(["saliency", "--checkpoint", str(tiny_ckpt), "--data", f"udacity:{data}",
                 "--frames", "6,12", "-o", str(out), "--grid", str(out / "grid.png"),
                 "--mp4", str(out / "v.mp4"), "--mp4-range", "0:20"]) == 0
    written = capsys.readouterr().out.split()
    assert len(written) == 4
    grid = cv2.imread(str(out / "grid.png"))
    assert grid.shape == (120, 160, 3)                    # 2 rows of (frame | overlay)
    assert (out / "v.mp4").stat().st_size > 1000
    assert main(["saliency", "--checkpoint", str(tiny_ckpt), "--data", f"udacity:{data}",
                 "--frames", "1", "-o", str(out)]) == 2   # not enough context: one line
    assert "earlier frames" in capsys.readouterr().err
