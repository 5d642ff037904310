"""The loss: J = 10 steer + speed + torque, masking of missing labels, the two unrolls."""

from __future__ import annotations

import math

import torch

from invehicle.model.deep_steering import DeepSteering
from invehicle.train.objective import TwoUnroll, UnrollStates, masked_loss

from .helpers import tiny_config


def test_weights_and_masking() -> None:
    pred = torch.tensor([[[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]]], requires_grad=True)
    target = torch.tensor([[[0.0, math.nan, 2.0], [math.nan, math.nan, 0.0]]])
    j, per_field = masked_loss(pred, target)
    # speed: one labelled frame, error 1; torque: none; angle: errors 1 and 1
    assert per_field.tolist() == [1.0, 0.0, 1.0]
    assert j.item() == 1.0 * 1.0 + 10.0 * 1.0
    j.backward()
    assert pred.grad[0, :, 1].abs().sum() == 0      # no gradient into an unlabelled field
    assert pred.grad[0, 1, 0] == 0                  # nor into a missing speed sample
    assert torch.isfinite(pred.grad).all()


def test_all_missing_gives_zero_not_nan() -> None:
    j, per_field = masked_loss(torch.ones(2, 4, 3), torch.full((2, 4, 3), math.nan))
    assert j.item() == 0.0 and torch.equal(per_field, torch.zeros(3))


def _setup(**cfg):
    torch.manual_seed(0)
    model = DeepSteering(tiny_config(**cfg)).eval()  # eval: no dropout, so runs compare
    r, t = model.config.receptive_frames, model.config.clip_frames
    clip = torch.rand(2, 3, t, model.config.height, model.config.width) * 2 - 1
    target = torch.randn(2, t, 3)
    s = model.initial_state(2)
    return model, r, clip, target, UnrollStates(s, s)


def test_ground_truth_unroll_sees_true_previous_state_autoregressive_does_not() -> None:
    model, r, clip, target, states = _setup()
    module = TwoUnroll(model, aux_weight=0.1)
    _j, parts, _s = module(clip, target, states)
    changed = target.clone()
    changed[:, r - 2, 2] += 5.0   # the true angle just before the first predicted frame
    _j2, parts2, _s2 = module(clip, changed, states)
    assert torch.equal(parts["ar"], parts2["ar"])           # own predictions only
    assert not torch.allclose(parts["gt"], parts2["gt"])    # fed the true angle


def test_main_term_follows_feedback_mode() -> None:
    for mode, main, aux in (("autoregressive", "ar", "gt"), ("measured", "gt", "ar")):
        model, _r, clip, target, states = _setup(feedback_mode=mode)
        j, parts, _s = TwoUnroll(model, aux_weight=0.25)(clip, target, states)
        w = torch.tensor([1.0, 1.0, 10.0])
        expected = (w * parts[main]).sum() + 0.25 * (w * parts[aux]).sum()
        assert torch.allclose(j, expected)


def test_without_feedback_the_unrolls_coincide() -> None:
    model, _r, clip, target, states = _setup(feedback=False)
    _j, parts, _s = TwoUnroll(model, 0.1)(clip, target, states)
    assert torch.equal(parts["gt"], parts["ar"])


def test_unlabelled_fields_are_not_fed_back() -> None:
    model, _r, clip, _target, states = _setup()
    model.feedback_mask.copy_(torch.tensor([0.0, 0.0, 1.0]))  # HMB_3: angle only
    feats, _h, _c = model.features(clip, states.gt)
    prev = torch.randn(2, feats.shape[1], 3)
    valid = torch.ones(2, feats.shape[1], dtype=torch.bool)
    other = prev.clone()
    other[..., :2] = torch.randn_like(other[..., :2]) * 100
    a = model.steer(feats, states.gt, prev, valid)[0]
    b = model.steer(feats, states.gt, other, valid)[0]
    assert torch.equal(a, b)


def test_state_reset_zeroes_only_marked_streams() -> None:
    model, _r, clip, target, states = _setup()
    _j, _p, new = TwoUnroll(model, 0.1)(clip, target, states)
    reset = new.reset(torch.tensor([True, False]))
    assert reset.ar.lstm_h[0].abs().sum() == 0 and reset.gt.conv_h[0].abs().sum() == 0
    assert torch.equal(reset.ar.lstm_h[1], new.ar.lstm_h[1])


def test_baselines_are_causal() -> None:
    import numpy as np

    from invehicle.model.baselines import BASELINES

    labels = np.arange(12, dtype=float).reshape(4, 3)
    out = {k: f(labels, (1.0, 2.0, 3.0)) for k, f in BASELINES.items()}
    assert (out["Zero"] == 0).all() and (out["Mean"][:, 2] == 3.0).all()
    assert np.isnan(out["Hold"][0]).all() and np.array_equal(out["Hold"][1:], labels[:-1])
