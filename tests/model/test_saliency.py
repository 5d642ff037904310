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


def test_a_same_padded_level_widens_the_field_by_half_its_kernel() -> None:
    """The ConvLSTM level (k3, stride 1, "same") over a k3 s1 valid layer on 7x7: deep unit
    (2, 2) of the 5x5 map reaches map cells 1..3, i.e. input rows and columns 1..5."""
    shallow = torch.ones(5, 5)
    deep = torch.zeros(5, 5)
    deep[2, 2] = 1.0
    mask = visual_backprop([shallow, deep], [(3, 1, 0), (3, 1, 1)], (7, 7))
    rows, cols = np.nonzero(mask.numpy())
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (1, 5, 1, 5)


def test_the_convlstm_shapes_the_deep_steering_mask() -> None:
    """Conv5 is part of the mask: changing only the ConvLSTM's weights changes it, and a model
    without a ConvLSTM has one level fewer."""
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    ds = DeepSteering(tiny_config(width=96, height=64))   # a 5x9 last map, not 1x3
    frames = rng.integers(0, 256, (ds.config.clip_frames, 64, 96, 3), dtype=np.uint8)
    before = saliency_for_frame(ds, frames)
    with torch.no_grad():
        ds.convlstm.gates.weight.normal_(0, 1.0)
    after = saliency_for_frame(ds, frames)
    assert np.abs(before - after).max() > 0.05
    plain = DeepSteering(tiny_config(width=96, height=64, convlstm=False))
    assert len(layer_geometry(plain)) == len(layer_geometry(ds)) - 1
    assert saliency_for_frame(plain, frames).shape == (64, 96)


def test_masks_have_the_input_size() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    ds = DeepSteering(tiny_config())
    frames = rng.integers(0, 256, (ds.config.receptive_frames, 32, 48, 3), dtype=np.uint8)
    mask = saliency_for_frame(ds, frames)
    assert mask.shape == (32, 48) and 0.0 <= mask.min() and mask.max() <= 1.0
    assert layer_geometry(ds) == [(8, 4, 0), (3, 2, 0), (3, 1, 0), (3, 1, 1)]  # + ConvLSTM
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
