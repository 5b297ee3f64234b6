"""Sub-pixel laser line detection (thesis Sec. 3.2), vectorised over all rows (or columns) of a frame.

Per row: the peak is the brightest pixel (the centre of a run of equal maxima: a saturated plateau); the
cross-section of the line is close to a Gaussian, whose logarithm is a parabola, so a parabola fitted by
least squares to the logarithm of the intensities around the peak gives the line's position at its extreme,
x = -b / 2a. Saturated pixels are left out of the fit; each point is weighted by the inverse variance of its
logarithm, I^2 / var(I) (read noise, plus shot noise where `shot_noise` is set), which brings the estimate
close to the Cramer-Rao bound."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lprf.errors import LprfError


class TrackerError(LprfError):
    pass


@dataclass
class TrackerConfig:
    scan: str = "rows"                 # rows: one point per image row; columns: one per column
    window: int = 9                    # pixels in the fit window (odd, >= 3)
    min_peak: float = 20.0             # peaks below this (after background) are no line
    min_snr: float = 5.0               # ... or below this many noise sigmas above the row's background
    saturation: int = 255              # this value and above are saturated
    reflections: str = "strongest"     # strongest | consistent (the peak agreeing with the neighbouring rows)
    shot_noise: float = 0.0            # variance per DN of signal (1 / electrons per DN); 0: read noise only
    roi: tuple = ()                    # (first, last) rows (or columns) to search; empty: all
    channel: str = "auto"              # auto | gray | red | bayer_rggb (red plane of an RGGB mosaic)

    def validate(self, shape):
        if self.scan not in ("rows", "columns"):
            raise TrackerError(f"scan '{self.scan}': use rows or columns")
        if self.window < 3 or self.window % 2 == 0:
            raise TrackerError(f"window {self.window}: use an odd number of pixels >= 3")
        across = shape[1] if self.scan == "rows" else shape[0]
        if self.window > across:
            raise TrackerError(f"window {self.window} px is wider than the image ({across} px across the line)")
        if self.reflections not in ("strongest", "consistent"):
            raise TrackerError(f"reflections '{self.reflections}': use strongest or consistent")
        if self.min_peak < 0 or self.min_snr < 0:
            raise TrackerError("min_peak and min_snr must not be negative")


def roi_from_region(region: dict, scan: str) -> tuple:
    """The search range (first, last) for cropping to a calibrated region (`rows` and `columns` spans, px,
    as the calibration stores them): the rows it covers when scanning rows, else its columns."""
    span = region["rows"] if scan == "rows" else region["columns"]
    return int(np.ceil(span[0])), int(np.floor(span[1]))


@dataclass
class LinePoints:
    """One entry per searched row (or column); `valid` says where a line was found."""

    u: np.ndarray            # column, px (sub-pixel)
    v: np.ndarray            # row, px
    peak: np.ndarray         # peak intensity above background
    width: np.ndarray        # Gaussian sigma, px
    quality: np.ndarray      # 0..1
    valid: np.ndarray
    scan: str = "rows"
    shape: tuple = field(default=(0, 0))

    def found(self) -> "LinePoints":
        k = self.valid
        return LinePoints(self.u[k], self.v[k], self.peak[k], self.width[k], self.quality[k], k[k], self.scan, self.shape)


def to_intensity(image: np.ndarray, channel: str = "auto", laser_off: np.ndarray | None = None) -> np.ndarray:
    """The laser's intensity plane: grey as it is, the red channel of RGB, the red plane of a Bayer RGGB
    mosaic (upsampled to full size by repetition); minus a laser-off frame when one is given."""
    if not isinstance(image, np.ndarray) or image.size == 0:
        raise TrackerError("the image is empty")
    if image.dtype != np.uint8:
        raise TrackerError(f"images must be 8-bit (uint8), not {image.dtype}")
    if image.ndim == 3:
        if image.shape[2] != 3:
            raise TrackerError(f"a colour image needs 3 channels, not {image.shape[2]}")
        plane = image[..., 0] if channel in ("auto", "red") else image.mean(axis=2).astype(np.uint8)
    elif image.ndim == 2:
        if channel == "bayer_rggb":
            red = image[0::2, 0::2]
            plane = np.repeat(np.repeat(red, 2, axis=0), 2, axis=1)[:image.shape[0], :image.shape[1]]
        else:
            plane = image
    else:
        raise TrackerError(f"an image has 2 or 3 dimensions, not {image.ndim}")
    if laser_off is not None:
        off = to_intensity(laser_off, channel)
        if off.shape != plane.shape:
            raise TrackerError(f"the laser-off frame is {off.shape}, the frame {plane.shape}")
        plane = np.clip(plane.astype(np.int16) - off, 0, 255).astype(np.uint8)
    return plane


def noise_sigma(plane: np.ndarray) -> float:
    """Robust per-frame noise estimate: the MAD of neighbouring-pixel differences on a sparse sample of
    pixel pairs (about 10,000 for 5 MP: the line covers too few of them to matter)."""
    step_r = max(1, plane.shape[0] // 100)
    step_c = max(2, plane.shape[1] // 50) | 1
    diff = plane[::step_r, 1::step_c].astype(np.int16) - plane[::step_r, 0:-1:step_c]
    mad = np.median(np.abs(diff - np.median(diff)))
    return max(1.4826 * mad / np.sqrt(2.0), 0.5)


def parabola_vertex(x: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Weighted least-squares parabola y = a x^2 + b x + c per row of (N, K) samples; returns (x0 = -b / 2a
    (thesis eq. 3.2), a). Rows that cannot be fitted give NaN."""
    s0 = w.sum(1)
    s1 = (w * x).sum(1)
    x2 = x * x
    s2 = (w * x2).sum(1)
    s3 = (w * x2 * x).sum(1)
    s4 = (w * x2 * x2).sum(1)
    t0 = (w * y).sum(1)
    t1 = (w * x * y).sum(1)
    t2 = (w * x2 * y).sum(1)
    # Normal equations [[s4 s3 s2] [s3 s2 s1] [s2 s1 s0]] [a b c] = [t2 t1 t0], by Cramer's rule.
    det = s4 * (s2 * s0 - s1 * s1) - s3 * (s3 * s0 - s1 * s2) + s2 * (s3 * s1 - s2 * s2)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (t2 * (s2 * s0 - s1 * s1) - s3 * (t1 * s0 - s1 * t0) + s2 * (t1 * s1 - s2 * t0)) / det
        b = (s4 * (t1 * s0 - t0 * s1) - t2 * (s3 * s0 - s1 * s2) + s2 * (s3 * t0 - s2 * t1)) / det
        x0 = -b / (2.0 * a)
    return x0, a


def detect(image: np.ndarray, config: TrackerConfig | None = None, laser_off: np.ndarray | None = None) -> LinePoints:
    """The laser line's sub-pixel points in `image` (uint8 mono, RGB or Bayer), per row or column."""
    config = config or TrackerConfig()
    plane = to_intensity(image, config.channel, laser_off)
    config.validate(plane.shape)
    if config.scan == "columns":
        plane = plane.T
    n_rows, n_cols = plane.shape
    first, last = (0, n_rows - 1) if not config.roi else (max(0, int(config.roi[0])), min(n_rows - 1, int(config.roi[1])))
    rows = np.arange(first, last + 1)
    data = plane[first:last + 1]
    half = config.window // 2
    peak_col = np.argmax(data, axis=1)
    peak_val = data[np.arange(len(rows)), peak_col].astype(np.float32)
    # A saturated top is a run of equal maxima: its centre (thesis: the mean of the tied positions) is the
    # pixel-level peak, and the window is centred there so that both flanks enter the fit.
    sat_rows = np.nonzero(peak_val >= config.saturation)[0]
    if sat_rows.size:
        last = n_cols - 1 - np.argmax(data[sat_rows, ::-1] >= config.saturation, axis=1)
        peak_col = peak_col.copy()
        peak_col[sat_rows] = (peak_col[sat_rows] + last) // 2

    # The window around each peak, kept inside the image.
    centre = np.clip(peak_col, half, n_cols - 1 - half)
    offsets = np.arange(-half, half + 1)
    cols = centre[:, None] + offsets[None, :]
    win = np.take_along_axis(data, cols, axis=1).astype(np.float32)

    saturated = win >= config.saturation
    # A plateau of equal maxima: its centre is the pixel-level peak (thesis: the mean of tied positions).
    at_max = win == peak_val[:, None]
    plateau_centre = (at_max * offsets).sum(1) / np.maximum(at_max.sum(1), 1) + centre

    background = np.minimum(win[:, 0], win[:, -1])
    signal = win - background[:, None]
    height = peak_val - background
    noise = noise_sigma(plane)
    valid = (height >= config.min_peak) & (height >= config.min_snr * noise)

    usable = (~saturated) & (signal > 0.5)
    logs = np.log(np.maximum(signal, 0.5))
    # Least squares on log I: each point weighted by the inverse variance of its logarithm, I^2 / var(I).
    variance = noise * noise + config.shot_noise * np.maximum(win, 0.0)
    weights = np.where(usable, signal * signal / variance, 0.0)
    x = np.broadcast_to(offsets.astype(np.float32), win.shape)
    x0, a = parabola_vertex(x, logs, weights)
    fitted = np.isfinite(x0) & (a < 0) & (np.abs(x0) <= half) & (usable.sum(1) >= 3)
    position = np.where(fitted, centre + x0, plateau_centre)
    # Where the whole top is saturated and the flanks cannot carry a fit, the plateau's centre stands.
    valid &= fitted | saturated.any(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        width = np.where(a < 0, np.sqrt(-0.5 / a), np.nan)

    if config.reflections == "consistent":
        position, height = _consistent_peaks(data, rows, position, height, peak_col, half, valid)

    quality = np.clip(height / (height + 10.0 * noise), 0, 1) * np.where(saturated.any(1), 0.5, 1.0) * fitted
    u, v = position.astype(np.float64), rows.astype(np.float64)
    if config.scan == "columns":
        u, v = v, u
    return LinePoints(u, v, height, np.nan_to_num(width, nan=0.0), quality.astype(np.float32), valid,
                      config.scan, image.shape[:2])


def _consistent_peaks(data, rows, position, height, peak_col, half, valid):
    """Where a second peak (a reflection) lies nearer to the line of the neighbouring rows than the
    strongest one, take the second one (pixel-level position refined by the centroid of its window)."""
    masked = data.copy()
    n = np.arange(len(rows))
    for k in range(-2 * half, 2 * half + 1):
        masked[n, np.clip(peak_col + k, 0, data.shape[1] - 1)] = 0
    second = np.argmax(masked, axis=1)
    second_val = masked[n, second].astype(np.float32)
    from scipy.ndimage import median_filter
    # The line of the neighbouring rows: a running median over 61 rows (a reflection must span fewer than 30).
    reference = median_filter(np.where(valid, position, np.nan), size=61, mode="nearest")
    ref = np.where(np.isfinite(reference), reference, position)
    take = valid & (second_val > 0.3 * (height + 1)) & (np.abs(second - ref) + 2 < np.abs(position - ref))
    if np.any(take):
        idx = np.nonzero(take)[0]
        offs = np.arange(-half, half + 1)
        cols = np.clip(second[idx, None] + offs, 0, data.shape[1] - 1)
        win = data[idx[:, None], cols].astype(np.float32)
        win -= win.min(1, keepdims=True)
        position = position.copy()
        position[idx] = (win * cols).sum(1) / np.maximum(win.sum(1), 1e-6)
        height = height.copy()
        height[idx] = second_val[idx]
    return position, height
