"""VisualBackProp (Bojarski et al. 2016): which pixels the convolutions respond to.

For every conv layer take the post-ReLU maps and average them over channels; start from the
deepest mean map, scale it up to the next-shallower layer's size with a transposed convolution of
all-ones weights whose kernel and stride equal that layer's (output padding makes the sizes
match), multiply pointwise with that layer's mean map, and so on down to the input; min-max
normalise to [0, 1].

For Deep Steering the 3-D layers are used at the time slice that ends at the frame being
explained (every layer's last output slice of the frame's receptive field), so the mask is the
spatial VisualBackProp of what the network sees at that frame. The ConvLSTM (the paper's
"Conv5", whose maps the paper's figures include) is the deepest level: its hidden state at
that frame, after the frames given, is averaged over channels as |H| (H = o * tanh(C) has no
ReLU, and either sign reaches its FC), and it maps back through its "same"-padded stride-1
kernel onto the last ST-Conv layer.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import DataError
from .deep_steering import DeepSteering
from .pilotnet import PilotNet
from .preprocess import Preprocess, to_tensor

__all__ = ["visual_backprop", "layer_geometry", "mean_maps", "saliency_for_frame", "overlay"]


def layer_geometry(model: nn.Module) -> list[tuple[int, int, int]]:
    """(spatial kernel, stride, padding) of every conv layer, shallow to deep; a Deep Steering
    model with a ConvLSTM ends with the ConvLSTM's (kernel, 1, kernel // 2)."""
    if isinstance(model, DeepSteering):
        levels = [(layer.spatial_kernel, layer.stride, 0) for layer in model.stconv]
        if model.convlstm is not None:
            k = model.config.convlstm_kernel
            levels.append((k, 1, k // 2))
        return levels
    return [(m.kernel_size[0], m.stride[0], m.padding[0]) for m in model.convs
            if isinstance(m, nn.Conv2d)]


def visual_backprop(means: list[Tensor], geometry: list[tuple[int, ...]],
                    input_hw: tuple[int, int]) -> Tensor:
    """Combine channel-mean maps ``means[l]`` [h_l, w_l] (shallow to deep) into an input mask.

    ``geometry[l]``: (kernel, stride) or (kernel, stride, padding) of level ``l``."""
    sizes = [tuple(m.shape) for m in means]
    cur = means[-1]
    for level in range(len(means) - 1, -1, -1):
        k, s, *rest = geometry[level]
        target = sizes[level - 1] if level > 0 else input_hw
        cur = _upscale(cur, k, s, rest[0] if rest else 0, target)
        if level > 0:
            cur = cur * means[level - 1]
    lo, hi = cur.min(), cur.max()
    return (cur - lo) / (hi - lo) if hi > lo else torch.zeros_like(cur)


def _upscale(x: Tensor, k: int, s: int, p: int, target: tuple[int, int]) -> Tensor:
    h, w = x.shape
    pad = (target[0] - ((h - 1) * s - 2 * p + k), target[1] - ((w - 1) * s - 2 * p + k))
    if min(pad) < 0 or max(pad) >= s:  # a valid conv leaves a remainder below the stride
        raise ValueError(f"visual backprop: cannot map {h}x{w} to {target} with k{k} s{s} "
                         f"p{p}")
    ones = x.new_ones(1, 1, k, k)
    return F.conv_transpose2d(x[None, None], ones, stride=s, padding=p,
                              output_padding=pad)[0, 0]


@torch.inference_mode()
def mean_maps(model: nn.Module, x: Tensor) -> list[Tensor]:
    """Channel means of every conv layer's post-ReLU output at the frame being explained.

    ``x``: PilotNet ``[1, 3, H, W]``; Deep Steering ``[1, 3, T, H, W]`` with T >= receptive
    field (the last frame is explained; the ConvLSTM runs over every slice of the clip from a
    zero state, so more frames give it more of the history it has in the car).
    """
    if isinstance(model, DeepSteering):
        outs = model.eval().stconv_outputs(x)
        means = [a[0, :, -1].mean(dim=0) for a in outs]
        if model.convlstm is not None:
            h, c = model.convlstm.initial_state(1, x)
            for t in range(outs[-1].shape[2]):
                h, c = model.convlstm(outs[-1][:, :, t], (h, c))
            means.append(h[0].abs().mean(dim=0))
        return means
    if isinstance(model, PilotNet):
        return [a[0].mean(dim=0) for a in model.eval().conv_outputs(x)]
    raise DataError(f"saliency: unsupported model {type(model).__name__}")


def saliency_for_frame(model: nn.Module, frames: np.ndarray) -> np.ndarray:
    """Mask [h, w] in [0, 1] over the network input for the last of ``frames`` (uint8 prepared
    [N, h, w, 3]; N >= the receptive field for Deep Steering, every frame given feeding its
    ConvLSTM; N = 1 for PilotNet)."""
    x = to_tensor(frames)
    if isinstance(model, DeepSteering):
        r = model.config.receptive_frames
        if len(frames) < r:
            raise DataError(f"saliency: need {r} frames of context, got {len(frames)}")
        x = x.permute(1, 0, 2, 3)[None]
    else:
        x = x[-1:]
    means = mean_maps(model, x)
    return visual_backprop(means, layer_geometry(model), frames.shape[1:3]).numpy()


def overlay(image_bgr: np.ndarray, mask: np.ndarray, pre: Preprocess,
            alpha: float = 0.5) -> np.ndarray:
    """The mask as a heat map over the original frame, in the region the network sees."""
    top, bottom = pre.crop_rows(image_bgr.shape[0])
    region = cv2.resize(mask.astype(np.float32), (image_bgr.shape[1], bottom - top),
                        interpolation=cv2.INTER_LINEAR)
    heat = cv2.applyColorMap((region * 255).astype(np.uint8), cv2.COLORMAP_JET)
    out = (image_bgr * 0.6).astype(np.uint8)  # outside the crop: dimmed, not coloured
    out[top:bottom] = cv2.addWeighted(image_bgr[top:bottom], 1 - alpha, heat, alpha, 0)
    return out
