"""Camera image -> network input: crop, resize, colour space, scaling.

One function used by training datasets, evaluation, saliency and the streaming predictor, so a
model sees exactly the same pixels in the car as in training whatever resolution the camera
delivers (intrinsics do not matter to the network; the crop is a fraction of the image height).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..errors import DataError

if TYPE_CHECKING:  # torch only where a tensor is made: the ONNX runtime path has no torch
    import torch

__all__ = ["Preprocess", "to_tensor"]

_COLOURS = {"rgb": cv2.COLOR_BGR2RGB, "yuv": cv2.COLOR_BGR2YUV}


@dataclass(frozen=True)
class Preprocess:
    """Remove ``crop_top``/``crop_bottom`` (fractions of the height), resize to width x height."""

    width: int
    height: int
    crop_top: float = 0.0
    crop_bottom: float = 0.0
    colour: str = "rgb"

    def crop_rows(self, source_height: int) -> tuple[int, int]:
        """First and one-past-last source row kept."""
        top = int(round(source_height * self.crop_top))
        bottom = source_height - int(round(source_height * self.crop_bottom))
        return top, bottom

    def apply(self, image_bgr: np.ndarray) -> np.ndarray:
        """``image_bgr`` HxWx3 uint8 at any size -> ``height x width x 3`` uint8 in ``colour``."""
        if (not isinstance(image_bgr, np.ndarray) or image_bgr.dtype != np.uint8
                or image_bgr.ndim != 3 or image_bgr.shape[2] != 3):
            shape = getattr(image_bgr, "shape", None)
            dtype = getattr(image_bgr, "dtype", type(image_bgr).__name__)
            raise DataError(f"image: expected an HxWx3 uint8 BGR array, got {dtype} {shape}")
        top, bottom = self.crop_rows(image_bgr.shape[0])
        if bottom - top < 2 or image_bgr.shape[1] < 2:
            raise DataError(f"image: {image_bgr.shape[1]}x{image_bgr.shape[0]} is too small")
        region = image_bgr[top:bottom]
        if region.shape[:2] != (self.height, self.width):
            region = cv2.resize(region, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(np.ascontiguousarray(region), _COLOURS[self.colour])


def to_tensor(frames: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint8 ``[..., H, W, 3]`` -> float32 ``[..., 3, H, W]`` scaled to [-1, 1]."""
    import torch

    t = torch.as_tensor(frames)
    return (t.movedim(-1, -3).to(torch.float32) / 127.5) - 1.0
