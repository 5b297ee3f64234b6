"""Frames with known laser lines, built analytically (independent of the virtual LPRF's renderer): a
Gaussian cross-section of width sigma and peak amplitude A, integrated over each pixel (erf), on a
background, with optional Gaussian read noise and saturation at 255. And the Cramer-Rao lower bound for
locating such a profile."""

from __future__ import annotations

import numpy as np
from scipy.special import erf


def gaussian_profile(x: np.ndarray, centre: np.ndarray | float, sigma: float, amplitude: float) -> np.ndarray:
    """Mean over each pixel [x - 0.5, x + 0.5] of amplitude * exp(-(x - centre)^2 / (2 sigma^2))."""
    s = np.sqrt(2.0) * sigma
    return amplitude * np.sqrt(np.pi / 2.0) * sigma * (erf((x + 0.5 - centre) / s) - erf((x - 0.5 - centre) / s))


def line_frame(
    height: int,
    width: int,
    centres: np.ndarray,
    sigma: float,
    amplitude: float,
    background: float = 5.0,
    noise: float = 0.0,
    seed: int = 0,
    electrons_per_dn: float = np.inf,
) -> np.ndarray:
    """One line profile per row, centred at `centres` (px); `noise` is the read noise (DN, Gaussian) and a
    finite `electrons_per_dn` adds Poisson shot noise on background and line (variance (background + f) /
    electrons_per_dn, DN^2), as `crlb_position` assumes. Rounded to whole DN and clipped to 0..255."""
    x = np.arange(width, dtype=np.float64)[None, :]
    img = background + gaussian_profile(x, np.asarray(centres, float)[:, None], sigma, amplitude)
    rng = np.random.default_rng(seed)
    if np.isfinite(electrons_per_dn):
        img = rng.poisson(img * electrons_per_dn) / electrons_per_dn
    if noise > 0:
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def crlb_position(
    sigma: float,
    amplitude: float,
    noise: float,
    phase: float = 0.0,
    half_width: int = 20,
    electrons_per_dn: float = np.inf,
    background: float = 0.0,
    stride: int = 1,
) -> float:
    """Cramer-Rao lower bound (standard deviation, px) of the centre of a pixel-integrated Gaussian profile,
    1 / sqrt(sum_k (d f_k / d mu)^2 / var_k), with per-pixel variance var_k = noise^2 + (background + f_k) /
    electrons_per_dn (read noise plus shot noise; infinite electrons per DN: read noise alone), from every
    `stride`-th pixel (2: a Bayer mosaic's red sites), `phase` px from one of them."""
    x = stride * np.arange(-half_width, half_width + 1, dtype=np.float64)
    s = np.sqrt(2.0) * sigma
    # d/dmu of the pixel mean: amplitude * (g(x - 0.5 - mu) - g(x + 0.5 - mu)), g the unit-peak Gaussian.
    g = lambda t: np.exp(-((t / s) ** 2))  # noqa: E731
    derivative = amplitude * (g(x - 0.5 - phase) - g(x + 0.5 - phase))
    variance = noise**2 + (background + gaussian_profile(x, phase, sigma, amplitude)) / electrons_per_dn
    return float(1.0 / np.sqrt(np.sum(derivative**2 / variance)))
