"""Tileable noise fields for textures and clouds.

Filtering white noise in the frequency domain gives noise that wraps around seamlessly (the
FFT is periodic), which is what a texture repeated over the road, or a panorama that closes on
itself at 360 degrees, needs; cv2's blurs have no wrap-around border for this.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["periodic_noise", "periodic_blur"]


def periodic_noise(rng: np.random.Generator, shape: tuple[int, int], slope: float,
                   aspect: float = 1.0) -> np.ndarray:
    """Tileable 1/f^slope noise, zero mean and unit variance; ``aspect`` > 1 stretches the
    features horizontally."""
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :] * aspect
    radius = np.sqrt(fx * fx + fy * fy)
    radius[0, 0] = 1.0
    spectrum = np.fft.rfft2(white) / radius ** slope
    spectrum[0, 0] = 0.0
    out = np.fft.irfft2(spectrum, s=shape)
    return (out - out.mean()) / max(float(out.std()), 1e-9)


def periodic_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of ``sigma`` pixels with wrap-around borders."""
    fy = np.fft.fftfreq(img.shape[0])[:, None]
    fx = np.fft.rfftfreq(img.shape[1])[None, :]
    gain = np.exp(-2.0 * (math.pi * sigma) ** 2 * (fx * fx + fy * fy))
    return np.fft.irfft2(np.fft.rfft2(img) * gain, s=img.shape)
