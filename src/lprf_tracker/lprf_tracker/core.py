"""Sub-pixel laser line detection (thesis Sec. 3.2), vectorised over all rows (or columns) of a frame and
tuned from the frame itself.

Per row: the peak is the brightest pixel (the centre of a run of equal maxima: a saturated plateau). The
line's cross-section is close to a Gaussian, whose logarithm is a parabola a t^2 + b t + c; its extreme
-b / 2a (eq. 3.2) is the line's position. The parabola's coefficients are fitted by weighted least squares on
the intensities themselves: the row's background plus exp(a t^2 + b t + c) in a window around the peak, each
pixel weighted by the inverse of its variance (read noise plus shot noise), saturated pixels left out. Two
Gauss-Newton steps from a close start reach the maximum-likelihood fit, whose spread is close to the
Cramer-Rao bound, and whose covariance gives each point's standard deviation.

Unless configured, what the fit needs is measured on the frame (the result's `tuning` says what was used):
- the line width: first from the full width at half maximum on a sample of rows, which sets the window
  (6 sigma: both flanks reach 3 sigma, 1 % of the peak; a saturated plateau and its flanks where wider); then
  the median width of the first step's fits, which holds the second step's widths (a weak prior);
- the read noise: differences of neighbouring pixels away from the line (on a laser-off-subtracted frame,
  clipped at 0, the positive half of the zero-mean difference), and each row's own, beside its window, which
  sets where a line is too faint to tell from the noise (`row_noise`);
- the shot noise (variance per DN of signal): the first step's residuals against the fitted signal, each
  residual's expected variance taken through the fit (`_estimate_shot_noise`).

On a narrow line the saturated rows are fitted once more with the pixel-integrated Gaussian itself, whose flanks,
all such a fit sees, the log-parabola of the pixels' centres matches least (`_refit_saturated`)."""

from __future__ import annotations

import functools
import math
import numbers
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from lprf.errors import LprfError


class TrackerError(LprfError):
    pass


AUTO_WINDOW = 0  # TrackerConfig.window: about 6 line sigmas, measured on the frame
AUTO_READ_NOISE = 0.0  # TrackerConfig.read_noise: measured on the frame
AUTO_SHOT_NOISE = -1.0  # TrackerConfig.shot_noise: estimated from the frame's fits

WINDOW_SIGMAS = 6.0  # the automatic window's span, line sigmas ...
FLANK_SIGMAS, FLANK_PIXELS = 2.0, 3  # ... or a saturated plateau's and this much beside it
AUTO_WINDOW_RANGE = (7, 61)  # px: 7 leaves background pixels beside the narrowest line (sigma 0.8 px)
WINDOW_WITHOUT_A_LINE = 9  # px, for a frame without a line to measure
MIN_FIT_PIXELS = 5  # unsaturated pixels a fit needs: 4 parameters (background, a, b, c) and one more
WIDTH_ROWS = 64  # rows a first line width is measured on
SAMPLE_ROWS = 128  # rows the shot noise is estimated on
WIDTH_PRIOR = 0.25  # relative spread of a row's width about the frame's line width (the prior) ...
WIDTH_PRIOR_SATURATED = 0.05  # ... and of a saturated row's
INTEGRATED_BELOW_SIGMA = 1.8  # samples (px; a mosaic's red sites): saturated rows of lines narrower than this
# are refitted, averaged over each sample's aperture (at 2 px it gained nothing), by this many Gauss-Newton
# steps from the log-parabola's fit (a second step changed the RMS by under 2 %) ...
SATURATED_STEPS = 1
FREE_WIDTH_STEPS = 3  # ... and with their width free, to measure it (a step changes it by 1.2 x at most)
MIN_INTEGRATED_SIGMA = 0.3  # samples: the narrowest averaged Gaussian a saturated row starts from
APERTURE_VARIANCE = 1.0 / 12.0  # a sample's own variance, averaging the profile over its aperture, per aperture^2
MIN_WIDTH_ROWS = 10  # unsaturated rows enough to measure the line's width on
MAX_STEP_SIGMAS = 0.5  # a fit step moves the line by at most this many line sigmas ...
MAX_WIDTH_STEP = 1.2  # ... and changes its width by at most this factor
MAX_OFF_PEAK = 1.5  # px (or a line sigma): a fitted top farther from the brightest pixel is not the line's
MAX_PLATEAU = 64  # px searched for the end of a saturated plateau ...
PLATEAU_CHUNK = 8  # ... this many at a time
PLATEAU_CENTRE_STD = np.sqrt(1.0 / 24.0)  # px: each end of a plateau is known within a pixel; the centre is their mean
REFLECTION_REFERENCE_ROWS = 61  # rows of the running median a second peak is judged against
NOISE_FLANK = 24  # px beyond each side of a row's window its own noise is measured on
SUPPORT_ROWS = 2  # a line point needs another within this many rows ...
SUPPORT_SLOPE = 2.0  # ... at most this many px a row apart, plus the window's half
REFLECTION_SEPARATION = 8  # px: with reflections='consistent', a second peak lies at least this far away


@dataclass
class TrackerConfig:
    scan: str = "rows"  # rows: one point per image row; columns: one per column
    window: int = AUTO_WINDOW  # fit window, px, odd >= 5; 0: about 6 line sigmas (measured)
    min_peak: float = 15.0  # peaks below this above the fitted background are no line
    min_snr: float = 5.0  # ... or below this many noise sigmas above the row's background
    saturation: int = 255  # this value and above are saturated
    reflections: str = "strongest"  # strongest | consistent (the peak agreeing with the neighbouring rows)
    read_noise: float = AUTO_READ_NOISE  # noise at the background, DN (> 0); 0: measured on the frame
    shot_noise: float = AUTO_SHOT_NOISE  # variance per DN of signal (1 / electrons per DN), >= 0 (0: read
    #                                      noise only); -1: estimated from the frame
    roi: tuple = ()  # (first, last) rows (or columns) to search; empty: all
    channel: str = "auto"  # auto | gray | red | bayer_rggb (red plane of an RGGB mosaic)

    def validate(self, shape: tuple[int, ...]) -> None:
        if self.scan not in ("rows", "columns"):
            raise TrackerError(f"scan '{self.scan}': use rows or columns")
        odd_enough = _is_integer(self.window) and self.window >= MIN_FIT_PIXELS and self.window % 2 == 1
        if not (odd_enough or (_is_integer(self.window) and self.window == AUTO_WINDOW)):
            raise TrackerError(
                f"window {self.window!r}: use an odd number of pixels >= {MIN_FIT_PIXELS}, or "
                f"{AUTO_WINDOW} for about {WINDOW_SIGMAS:g} line sigmas measured on the frame"
            )
        across = shape[1] if self.scan == "rows" else shape[0]
        if self.window > across:
            raise TrackerError(f"window {self.window} px is wider than the image ({across} px across the line)")
        if across < MIN_FIT_PIXELS:
            raise TrackerError(f"the image is {across} px across the line; the fit needs {MIN_FIT_PIXELS}")
        if not _is_number(self.read_noise) or self.read_noise < 0:
            raise TrackerError(
                f"read_noise {self.read_noise!r}: use a noise > 0 DN, or {AUTO_READ_NOISE:g} to measure it on the frame"
            )
        if not _is_number(self.shot_noise) or (self.shot_noise < 0 and self.shot_noise != AUTO_SHOT_NOISE):
            raise TrackerError(
                f"shot_noise {self.shot_noise!r}: use a variance per DN >= 0 (1 / electrons per "
                f"DN; 0: read noise only), or {AUTO_SHOT_NOISE:g} to estimate it from the frame"
            )
        if self.roi:
            span = shape[0] if self.scan == "rows" else shape[1]
            if (
                len(self.roi) != 2
                or not all(_is_number(v) for v in self.roi)
                or not self.roi[0] <= self.roi[1]
                or self.roi[1] < 0
                or self.roi[0] > span - 1
            ):
                raise TrackerError(
                    f"roi {tuple(self.roi)!r}: give (first, last) {self.scan} with first <= last, overlapping the "
                    f"image's 0..{span - 1}"
                )
        if self.reflections not in ("strongest", "consistent"):
            raise TrackerError(f"reflections '{self.reflections}': use strongest or consistent")
        if not _is_number(self.min_peak) or not _is_number(self.min_snr) or self.min_peak < 0 or self.min_snr < 0:
            raise TrackerError(f"min_peak {self.min_peak!r}, min_snr {self.min_snr!r}: both must be numbers >= 0")


def _is_integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Tuning:
    """What the fit of one frame used, and where each value came from."""

    window: int  # px
    line_sigma_px: float  # median fitted Gaussian sigma of (up to 512) rows with a line (NaN: none)
    read_noise_dn: float  # noise at the background: read noise, quantisation, the background's shot noise
    shot_noise: float  # variance per DN of signal (1 / electrons per DN)
    window_from: str
    read_noise_from: str
    shot_noise_from: str

    def summary(self) -> dict:
        """The values as strings, for diagnostics and logs."""
        return {
            "window px": str(self.window),
            "window from": self.window_from,
            "line sigma px": f"{self.line_sigma_px:.3f}",
            "read noise DN": f"{self.read_noise_dn:.3f}",
            "read noise from": self.read_noise_from,
            "shot noise DN2/DN": f"{self.shot_noise:.4f}",
            "shot noise from": self.shot_noise_from,
        }


def roi_from_region(region: dict, scan: str) -> tuple:
    """The search range (first, last) for cropping to a calibrated region (`rows` and `columns` spans, px,
    as the calibration stores them): the rows it covers when scanning rows, else its columns."""
    span = region["rows"] if scan == "rows" else region["columns"]
    return int(np.ceil(span[0])), int(np.floor(span[1]))


@dataclass
class LinePoints:
    """One entry per searched row (or column; of a Bayer mosaic, per row or column of red sites); `valid` says
    where a line was found."""

    u: np.ndarray  # column, px (sub-pixel)
    v: np.ndarray  # row, px
    peak: np.ndarray  # peak intensity above background
    width: np.ndarray  # Gaussian sigma, px
    quality: np.ndarray  # 0..1
    valid: np.ndarray
    position_std: np.ndarray  # standard deviation of the position across the line, px (inf where no line)
    scan: str = "rows"
    shape: tuple = field(default=(0, 0))
    tuning: Tuning | None = None

    def found(self) -> "LinePoints":
        k = self.valid
        return LinePoints(
            self.u[k],
            self.v[k],
            self.peak[k],
            self.width[k],
            self.quality[k],
            k[k],
            self.position_std[k],
            self.scan,
            self.shape,
            self.tuning,
        )


def to_intensity(image: np.ndarray, channel: str = "auto", laser_off: np.ndarray | None = None) -> np.ndarray:
    """The laser's intensity plane: grey as it is, the red channel of RGB, the red plane of a Bayer RGGB
    mosaic (repeated to full size, for looking values up at the frame's pixels: `detect` itself fits a
    mosaic on its red sites alone); minus a laser-off frame when one is given."""
    if not isinstance(image, np.ndarray) or image.size == 0:
        raise TrackerError("the image is empty")
    if image.dtype != np.uint8:
        raise TrackerError(f"images must be 8-bit (uint8), not {image.dtype}")
    if image.ndim == 3:
        if channel == "bayer_rggb":
            raise TrackerError(f"channel bayer_rggb reads a mosaic of one plane, not a {image.shape} colour image")
        if image.shape[2] != 3:
            raise TrackerError(f"a colour image needs 3 channels, not {image.shape[2]}")
        plane = image[..., 0] if channel in ("auto", "red") else image.mean(axis=2).astype(np.uint8)
    elif image.ndim == 2:
        if channel == "bayer_rggb":
            plane = np.repeat(np.repeat(_red_sites(image), 2, axis=0), 2, axis=1)[: image.shape[0], : image.shape[1]]
        else:
            plane = image
    else:
        raise TrackerError(f"an image has 2 or 3 dimensions, not {image.ndim}")
    if laser_off is not None:
        off = to_intensity(laser_off, channel)
        if off.shape != plane.shape:
            raise TrackerError(f"the laser-off frame is {off.shape}, the frame {plane.shape}")
        plane = _minus_laser_off(plane, off)
    return plane


def _minus_laser_off(plane: np.ndarray, off: np.ndarray) -> np.ndarray:
    """The laser-on plane less its laser-off plane, clipped at 0 (8 bit)."""
    return np.clip(plane.astype(np.int16) - off, 0, 255).astype(np.uint8)


def noise_sigma(samples: np.ndarray, clipped: bool) -> np.ndarray:
    """The noise sigma, DN, of each row of `samples`, a sample of the background.
    - A plain frame: `samples` are differences of neighbouring pixels, which a smooth background cancels.
      Sigma is their RMS within 4 robust sigmas (the median absolute difference alone moves in whole-DN steps
      at low noise), over sqrt 2.
    - A laser-off-subtracted frame is clipped at 0: its background is the positive half of zero-mean noise,
      whose spread, and its differences', is sqrt 0.34 of the noise's. `samples` are pixels; sigma is the
      root of twice the mean square of their excess over their median (0, unless the light changed between
      the frames or the line's skirt reaches them, which would otherwise count as noise), the pixels under it
      included, within 4 robust sigmas (the excess's 75th percentile over 0.674, the normal's quantile)."""
    samples = np.atleast_2d(samples).astype(np.float32)
    if clipped:
        middle = math.ceil(0.5 * (samples.shape[1] - 1))
        samples = np.maximum(samples - np.partition(samples, middle, axis=1)[:, middle : middle + 1], 0.0)
    size = np.abs(samples)
    q, robust_of, moment = (0.75, 1.0 / 0.6745, 2.0) if clipped else (0.5, 1.4826, 0.5)
    k = math.ceil(q * (samples.shape[1] - 1))
    robust = robust_of * np.partition(size, k, axis=1)[:, k : k + 1]
    inlier = size <= np.maximum(4.0 * robust, 1.0)
    mean_square = np.einsum("ij,ij->i", samples * inlier, samples) / np.maximum(inlier.sum(1), 1)
    return np.sqrt(moment * mean_square)


def background_noise(
    data: np.ndarray, peak_col: np.ndarray, line_half_width: int, clipped: bool = False
) -> tuple[float, float]:
    """(noise sigma, level) of the background, DN, from a sparse sample of neighbouring-pixel pairs (about
    1,600 at 5 MP) farther than `line_half_width` from their row's peak (`noise_sigma`; `clipped`: the frame
    is laser-off-subtracted)."""
    step_r = max(1, data.shape[0] // 40)
    step_c = max(2, data.shape[1] // 40) | 1
    sample = data[::step_r]
    left = np.arange(0, data.shape[1] - 1, step_c)
    away = np.abs(left[None, :] - peak_col[::step_r, None]) > line_half_width
    if away.sum() < 10:  # a narrow image: the line's neighbourhood is all there is
        away[:] = True
    level = sample[:, left][away]
    samples = level if clipped else sample[:, left + 1][away].astype(np.float32) - level
    return max(float(noise_sigma(samples, clipped)[0]), 0.3), _median(level)


def row_noise(data: np.ndarray, centre: np.ndarray, half: int, clipped: bool) -> np.ndarray:
    """The background noise of each row, DN (`noise_sigma`), on NOISE_FLANK pixels beyond each side of
    its window (centred on `centre`, `half` px each way), or, where one side meets the image's edge, on twice
    as many beyond the other. A bright part of the scene has more shot noise than the frame's background as a
    whole: the brightest noise pixel of a row without a line stands that much higher. 0 where the image is too
    narrow for the flanks."""
    n_rows, n_cols = data.shape
    if n_cols < 2 * half + 1 + 2 * NOISE_FLANK:
        return np.zeros(n_rows, np.float32)
    left, right = centre - half - NOISE_FLANK, centre + half + 1
    left, right = (
        np.where(left < 0, right + NOISE_FLANK, left),
        np.where(right > n_cols - NOISE_FLANK, left - NOISE_FLANK, right),
    )
    flanks = np.lib.stride_tricks.sliding_window_view(data, NOISE_FLANK, axis=1)
    rows = np.arange(n_rows)
    sides = [flanks[rows, np.clip(start, 0, n_cols - NOISE_FLANK)].astype(np.float32) for start in (left, right)]
    if clipped:
        return noise_sigma(np.concatenate(sides, axis=1), True)
    return noise_sigma(np.concatenate([np.diff(side, axis=1) for side in sides], axis=1), False)


def supported(position: np.ndarray, valid: np.ndarray, half: int) -> np.ndarray:
    """Where a valid row's point has another within SUPPORT_ROWS rows, at most SUPPORT_SLOPE px a row (plus
    the window's half) apart. A line runs on from row to row; the brightest noise pixel of a row without one
    stands at a column of its own. Even at 5 noise sigmas a lit table's rows of 1,000 pixels give such a peak
    every few hundred rows, since a row's own noise is known only within 15 % from its flanks."""
    near = np.zeros_like(valid)
    for k in range(1, SUPPORT_ROWS + 1):
        with np.errstate(invalid="ignore"):
            pair = valid[k:] & valid[:-k] & (np.abs(position[k:] - position[:-k]) <= k * SUPPORT_SLOPE + half)
        near[k:] |= pair
        near[:-k] |= pair
    return valid & near


def parabola_vertex(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The extreme of the parabola a x^2 + b x + c: x0 = -b / 2a (thesis eq. 3.2)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return -b / (2.0 * a)


def _vertex_variance(a, b, cov_bb, cov_ab, cov_aa):
    """Variance of x0 = -b / 2a from the covariance of (a, b), to first order."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d_b = -1.0 / (2.0 * a)
        d_a = b / (2.0 * a * a)
        return d_b * d_b * cov_bb + 2.0 * d_b * d_a * cov_ab + d_a * d_a * cov_aa


# A symmetric 3x3 matrix per row as its entries (00, 01, 02, 11, 12, 22): the cofactor of each is
# m[A] m[B] - m[C] m[D], and FULL lays the six out as the 3x3 matrix.
_COFACTOR = (
    np.array([3, 2, 1, 0, 1, 0]),
    np.array([5, 4, 4, 5, 2, 3]),
    np.array([4, 1, 2, 2, 0, 1]),
    np.array([4, 5, 3, 2, 4, 1]),
)
_FULL = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
_ROW, _COLUMN = np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2])


def _solve_symmetric_3x3(m: np.ndarray, r: np.ndarray):
    """Per row, the solution p of the symmetric system M p = r and M^-1, M and M^-1 as their six entries;
    component first: m (6, rows), r (3, rows). By cofactors: a batched LAPACK solve costs four times as much
    on 3x3 systems."""
    a, b, c, d = _COFACTOR
    cofactor = m[a] * m[b] - m[c] * m[d]
    inverse = cofactor / np.einsum("ij,ij->j", m[:3], cofactor[:3])  # singular rows: NaN, unfitted
    return np.einsum("ijn,jn->in", inverse[_FULL], r), inverse


@functools.lru_cache(maxsize=None)
def _offsets(half: int):
    """(the powers t^0 .. t^4 (K, 5), the basis 1, t, t^2 (3, K)) of the scaled offsets t = offset / half of a
    window of 2 half + 1 pixels."""
    t = (np.arange(-half, half + 1) / half).astype(np.float32)
    powers = np.stack([t**k for k in range(5)], axis=1)
    return powers, np.ascontiguousarray(powers[:, :3].T)


@dataclass(frozen=True)
class _Window:
    """Each row's fit window: its pixels, which of them enter the fit (`mask`: 1, saturated: 0), and the
    scaled offsets t = offset / half with their powers (scaled, the normal equations stay well conditioned
    in float32)."""

    pixels: np.ndarray  # (rows, K) float32
    mask: np.ndarray  # (rows, K) float32
    centre: np.ndarray  # each row's window centre, px
    free_background: np.ndarray  # 1: the background is fitted; 0: it stays at the window's lower end pixel
    half: int
    saturation: int
    powers: np.ndarray  # (K, 5): t^0 .. t^4
    basis: np.ndarray  # (3, K): 1, t, t^2

    @staticmethod
    def around(data: np.ndarray, wanted: np.ndarray, half: int, saturation: int) -> "_Window":
        """The windows centred on `wanted` (px), kept inside the image. Where that moves a window, the line's
        far flank is cut off by the image's edge, and the background cannot be told from the line's width: it
        is not fitted but taken from the window's far end."""
        centre = np.clip(wanted, half, data.shape[1] - 1 - half)
        index = (np.arange(data.shape[0]) * data.shape[1] + centre)[:, None] + np.arange(-half, half + 1)
        pixels = data.reshape(-1)[index].astype(np.float32)
        powers, basis = _offsets(half)
        return _Window(
            pixels,
            (pixels < saturation).astype(np.float32),
            centre,
            (centre == wanted).astype(np.float64),
            half,
            saturation,
            powers,
            basis,
        )

    def rows(self, index) -> "_Window":
        return replace(
            self,
            pixels=self.pixels[index],
            mask=self.mask[index],
            centre=self.centre[index],
            free_background=self.free_background[index],
        )


@dataclass
class _Profiles:
    """Per row: the background and the log-parabola c + b t + a t^2 of the signal above it (scaled offsets),
    theta = (c, b, a), with the covariance of theta from the last step (entries 00, 01, 02, 11, 12, 22)."""

    background: np.ndarray  # (rows,)
    theta: np.ndarray  # (3, rows)
    cov: np.ndarray | None = None  # (6, rows)

    def rows(self, index) -> "_Profiles":
        """These rows' profiles, without the covariance."""
        return _Profiles(self.background[index], self.theta[:, index])

    @property
    def b(self):
        return self.theta[1]

    @property
    def a(self):
        return self.theta[2]


@dataclass(frozen=True)
class _WidthPrior:
    """A prior on the curvature a (scaled offsets) from the frame's line width: it keeps the fits of the
    faintest rows from wandering off to a width the line does not have, and barely moves the others."""

    a: float
    weight: np.ndarray | float  # 1 / variance of a, per row or for all

    @staticmethod
    def of(line_sigma: float, half: int, spread=None) -> "_WidthPrior":
        """The prior for a line of Gaussian sigma `line_sigma` px, with a relative spread of the width of
        `spread` (per row or for all; WIDTH_PRIOR where None)."""
        a = -0.5 * (half / line_sigma) ** 2
        return _WidthPrior(a, 1.0 / (2.0 * (WIDTH_PRIOR if spread is None else spread) * a) ** 2)  # da / a = -2 ds / s


def _prior_start(win: _Window, prior: _WidthPrior, plateau: np.ndarray, peak_position: np.ndarray) -> _Profiles:
    """The starting profile, of the prior's width over the window's lower end pixel. Its top: where a
    Gaussian of that width through the peak pixel's neighbours has it (within a pixel), as high as the peak
    pixel; on a saturated row at the plateau's centre, as high as a Gaussian that crosses the top of the
    range at the plateau's ends. Closer to the optimum than a log-parabola on faint rows, whose few noisy
    logarithms can start the steps off towards a noise spike."""
    background = np.minimum(win.pixels[:, 0], win.pixels[:, -1]).astype(np.float64)
    h = win.half
    a_px = prior.a / (h * h)  # the curvature per px^2: -1 / (2 sigma^2)
    peak = peak_position - win.centre  # px from the window's centre (off it where the window was clipped)
    k = np.clip(np.rint(peak).astype(np.int64), 1 - h, h - 1) + h
    neighbours, usable = win.pixels[:, h - 1 : h + 2], win.mask[:, h - 1 : h + 2]
    moved = np.nonzero(k != h)[0]
    if moved.size:
        neighbours, usable = neighbours.copy(), usable.copy()
        around = k[moved, None] + np.arange(-1, 2)
        neighbours[moved], usable[moved] = win.pixels[moved[:, None], around], win.mask[moved[:, None], around]
    signal = np.maximum(neighbours - background[:, None], 0.5)
    # ln s(x) = ln A + a (x - x0)^2 at x = -1, 1 (px): ln s(1) - ln s(-1) = -4 a x0.
    refined = np.clip((np.log(signal[:, 2]) - np.log(signal[:, 0])) / (-4.0 * a_px), -1.0, 1.0)
    saturated = plateau > 0
    whole = ~saturated & (usable[:, 0] * usable[:, 1] * usable[:, 2] > 0)
    offset = np.where(whole, k - h + refined, peak)
    top = np.maximum(win.saturation - background, 1.0)
    log_height = np.where(saturated, np.log(top) - a_px * (plateau / 2.0) ** 2, np.log(np.maximum(signal[:, 1], 1.0)))
    t0 = offset / h
    a = np.full_like(background, prior.a)
    return _Profiles(background, np.stack([log_height + a * t0 * t0, -2.0 * a * t0, a]))


def _model(win: _Window, p: _Profiles):
    """(model, residual) per pixel: the fitted signal exp(c + b t + a t^2) and pixel - background - model."""
    exponent = p.theta.T.astype(np.float32) @ win.basis
    # Capped far above any 8-bit signal (a row that does not converge must not overflow) and far below one
    # DN (denormal results cost ten times as much).
    model = np.exp(np.clip(exponent, -30.0, 8.0))
    return model, win.pixels - p.background.astype(np.float32)[:, None] - model


def _gauss_newton_step(
    win: _Window, p: _Profiles, model, residual, read_var: float, shot_noise: float, prior: _WidthPrior
) -> _Profiles:
    """One Gauss-Newton step of the weighted least squares on the intensities, weights the inverse pixel
    variances 1 / (read_var + shot_noise m), saturated pixels 0. A pixel's Jacobian is (1, m, m t, m t^2) for
    (background, c, b, a); the background is eliminated (Schur complement), leaving a 3x3 system per row,
    whose inverse is the covariance of (c, b, a)."""
    weight = win.mask * (1.0 / read_var) if shot_noise == 0 else win.mask / (read_var + shot_noise * model)
    wm = weight * model
    # Per-row sums, component first: (k, rows).
    s = (win.powers.T @ (wm * model).T).astype(np.float64)  # sum w m^2 t^k, k = 0..4
    u = (win.powers[:, :3].T @ wm.T).astype(np.float64)  # sum w m t^k, k = 0..2
    r = (win.powers[:, :3].T @ (wm * residual).T).astype(np.float64)  # sum w m r t^k
    w_sum = (weight @ win.powers[:, 0]).astype(np.float64)
    wr_sum = ((weight * residual) @ win.powers[:, 0]).astype(np.float64)
    # A fixed background (free_background 0) leaves the plain 3x3 system and no background step.
    share = win.free_background / w_sum
    mean = u * share  # weighted means of m t^k
    wr_mean = wr_sum * share
    m = s[_ROW + _COLUMN] - u[_ROW] * mean[_COLUMN]
    m[5] += prior.weight
    rhs = r - u * wr_mean
    rhs[2] += prior.weight * (prior.a - p.a)
    step, cov = _solve_symmetric_3x3(m, rhs)
    d_background = wr_mean - np.einsum("ij,ij->j", mean, step)
    scale = _step_scale(p, step, win.half)
    return _Profiles(p.background + scale * d_background, p.theta + scale * step, cov)


def _step_scale(p: _Profiles, step: np.ndarray, half: int):
    """How much of a Gauss-Newton step to take, per row: all of it, unless it would move the line by more
    than MAX_STEP_SIGMAS of its width or change the width by more than a factor MAX_WIDTH_STEP. A full step
    far from the optimum (a noisy row, a saturated top with few flank pixels) can throw the fit off the line
    for good. (Rows without a line give NaN here, under the caller's errstate, and take the full step.)"""
    a, b = p.a, p.b
    ratio = step[2] / a  # a scales with 1 / sigma^2
    move = np.abs((b + step[1]) / (a + step[2]) - b / a) * (half / 2.0)  # of x0 = -b / 2a, px
    by_move = MAX_STEP_SIGMAS * half * np.sqrt(-0.5 / a) / move
    by_width = np.where(ratio > 0, (MAX_WIDTH_STEP**2 - 1.0) / ratio, (1.0 - MAX_WIDTH_STEP**-2) / -ratio)
    scale = np.minimum(1.0, np.minimum(by_move, by_width))
    return np.where(scale > 0, scale, 1.0)  # NaN compares False: the full step


_HANKEL = np.add.outer(np.arange(3), np.arange(3))  # (i, j) -> i + j: moment matrices from moments t^0 .. t^4


def _estimate_shot_noise(win: _Window, model: np.ndarray, residual: np.ndarray, read_var: float) -> float:
    """Shot-noise variance per DN of signal g from the residuals of a sample of rows' fits, the fits as in
    `_gauss_newton_step` at equal weights (read noise alone).

    Linearised, the fitted residuals are r = (I - H) e with H the fit's projection, so that E[r_k^2] =
    v_k (1 - 2 H_kk) + sum_j H_kj^2 v_j, v = read_var + g m: linear in g, and exact also where the fit
    absorbs much of a pixel's noise (the few pixels of a narrow line). At equal weights sum_j H_kj^2 = H_kk,
    and with the background eliminated H_kj = 1 / n + d_k^T S^-1 d_j, d = m (1, t, t^2) less its mean over
    the row's n unsaturated pixels, S = sum d d^T; the sums over j become per-row moments. g by weighted
    least squares on r_k^2 (weights 1 / E[r_k^2]^2, residuals beyond 5 sigma left out)."""
    mask, powers = win.mask, win.powers
    masked_model = mask * model
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_n = 1.0 / (mask @ powers[:, 0])[:, None]
        moments = [(masked_model * model**k) @ powers for k in range(3)]  # sum m^(k+1) t^i, (rows, 5)
        mean = moments[0][:, :3] * inv_n  # mean of m (1, t, t^2)
        d = model[:, None, :] * powers.T[None, :3, :] - mean[:, :, None]  # (rows, 3, K)
        s = moments[1][:, _ROW + _COLUMN] - mean[:, _ROW] * mean[:, _COLUMN] / inv_n
        _, inverse = _solve_symmetric_3x3(s.T, np.zeros((3, len(s))))
        e = inverse.T[:, _FULL] @ d
        leverage = mask * (inv_n + np.einsum("nik,nik->nk", d, e))
        masked_residual = mask * residual
        residual_sum = masked_residual @ powers[:, 0]
        dr = (masked_residual * model) @ powers[:, :3] - mean * residual_sum[:, None]  # sum d r
        fitted = residual - residual_sum[:, None] * inv_n - np.einsum("nik,ni->nk", e, dr)
        # sum_j m_j H_kj^2 = sum m / n^2 + 2 / n e_k . sum m d + e_k^T (sum m d d^T) e_k
        m0 = moments[0][:, :1]
        m1 = moments[1][:, :3]
        gamma = (
            moments[2][:, _HANKEL]
            - mean[:, :, None] * m1[:, None, :]
            - m1[:, :, None] * mean[:, None, :]
            + m0[:, :, None] * mean[:, :, None] * mean[:, None, :]
        )
        spread = (
            m0 * inv_n * inv_n
            + 2.0 * inv_n * np.einsum("nik,ni->nk", e, m1 - mean * m0)
            + np.einsum("nik,nik->nk", e, gamma @ e)
        )
        from_read = 1.0 - leverage
        from_shot = model * (1.0 - 2.0 * leverage) + spread
    use = (mask > 0) & np.isfinite(from_shot) & np.isfinite(fitted) & (from_read > 0)
    from_read, from_shot = from_read[use].astype(np.float64), from_shot[use].astype(np.float64)
    squared = fitted[use].astype(np.float64) ** 2
    if squared.size < 10:
        return 0.0
    from_shot_squared = from_shot * from_shot
    excess = squared - read_var * from_read
    gain = 0.0
    for _ in range(2):  # the regression's weights depend on its estimate: the second pass uses the first's
        expected = np.maximum(read_var * from_read + gain * from_shot, 1e-12)
        weight = (squared < 25.0 * expected) / (expected * expected)
        information = np.dot(weight, from_shot_squared)
        if not information > 0:  # no pixel's variance depends on the signal: nothing to see it in
            return 0.0
        gain = max(float(np.dot(weight * from_shot, excess) / information), 0.0)
    return gain


@dataclass(frozen=True)
class _Fit:
    profiles: _Profiles
    line_sigma: float  # median fitted sigma of the rows with a line after the first step, px
    shot_noise: float  # the shot noise of the second step
    shot_noise_rows: int = 0  # rows it was estimated on
    width_from_whole_rows: bool = False  # line_sigma from unsaturated rows (else from every converged row)


def _fit(
    win: _Window,
    read_var: float,
    shot_noise: float | None,
    rough_sigma: float,
    line_rows: np.ndarray,
    plateau: np.ndarray,
    plateau_centre: np.ndarray,
) -> _Fit:
    """The profiles of every row in `win`: a start of width `rough_sigma`, then two Gauss-Newton steps.
    After the first, the rows with a line (`line_rows`; the unsaturated ones, where there are enough) give
    the line's width for the second step's prior and, where `shot_noise` is None, the shot noise (the first
    step then weighs at read noise alone)."""
    prior = _WidthPrior.of(rough_sigma, win.half)
    p = _prior_start(win, prior, plateau, plateau_centre)
    p = _gauss_newton_step(win, p, *_model(win, p), read_var, shot_noise or 0.0, prior)
    model, residual = _model(win, p)
    converged = line_rows & (p.a < 0) & np.isfinite(p.theta[0])
    if not converged.any():
        return _Fit(p, float("nan"), shot_noise or 0.0)
    saturated = plateau > 0
    whole = converged & ~saturated
    from_whole = bool(whole.sum() >= MIN_WIDTH_ROWS)
    measured = _spread(np.nonzero(whole if from_whole else converged)[0], 4 * SAMPLE_ROWS)
    line_sigma = win.half * np.sqrt(-0.5 / _median(p.a[measured]))  # sigma is monotonic in a: the same median
    shot_noise_rows = 0
    if shot_noise is None:  # on rows whose background is fitted, as _estimate_shot_noise assumes
        rows = _spread(np.nonzero(converged & (win.free_background > 0))[0], SAMPLE_ROWS)
        shot_noise = _estimate_shot_noise(win.rows(rows), model[rows], residual[rows], read_var)
        shot_noise_rows = rows.size
    # A saturated row's flanks say little about its width: the line's width, measured over all rows, holds it.
    prior = _WidthPrior.of(line_sigma, win.half, np.where(saturated, WIDTH_PRIOR_SATURATED, WIDTH_PRIOR))
    return _Fit(
        _gauss_newton_step(win, p, model, residual, read_var, shot_noise, prior),
        line_sigma,
        shot_noise,
        shot_noise_rows,
        from_whole,
    )


def _erf(x: np.ndarray, exp_minus_x2: np.ndarray) -> np.ndarray:
    """erf(x) within 1.5e-7 (Abramowitz and Stegun 7.1.26) from exp(-x^2), which the caller has: scipy's erf
    costs five times the whole of this on a frame's windows."""
    c = np.array([0.3275911, 0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429], x.dtype)
    t = 1.0 / (1.0 + c[0] * np.abs(x))
    poly = t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    return np.copysign(1.0 - poly * exp_minus_x2, x)


def _integrated_gaussian(half: int, centre: np.ndarray, sigma: np.ndarray, aperture: float):
    """(g, dg / d centre, dg / d sigma), per row and sample of a window of 2 half + 1 samples, of the
    unit-amplitude Gaussian averaged over each sample's aperture [x - a / 2, x + a / 2] (its centre and sigma per
    row, in samples; a = 1: a pixel of a full frame, 0.5: a Bayer mosaic's red site):
    g = sqrt(pi / 2) sigma (erf(u+) - erf(u-)) / a, u+- = (x +- a / 2 - centre) / (sqrt 2 sigma), from the erf
    and the exp at the apertures' edges (neighbours share them where a = 1)."""
    scale = np.float32(np.sqrt(2.0)) * sigma[:, None]
    if aperture == 1.0:
        u = (np.arange(-half - 0.5, half + 1.0, dtype=np.float32) - centre[:, None]) / scale
        lower, upper = np.s_[:, :-1], np.s_[:, 1:]
    else:
        x = np.arange(-half, half + 1, dtype=np.float32)
        edges = np.concatenate([x - np.float32(aperture / 2), x + np.float32(aperture / 2)])
        u = (edges - centre[:, None]) / scale
        lower, upper = np.s_[:, : x.size], np.s_[:, x.size :]
    at = np.exp(-u * u)
    erf_u, u_at = _erf(u, at), u * at
    spread = (erf_u[upper] - erf_u[lower]) / np.float32(aperture)
    half_pi, root2 = np.float32(np.sqrt(np.pi / 2.0)), np.float32(np.sqrt(2.0) / aperture)
    return (
        half_pi * sigma[:, None] * spread,
        (at[lower] - at[upper]) / np.float32(aperture),
        half_pi * spread - root2 * (u_at[upper] - u_at[lower]),
    )


def _refit_saturated(
    win: _Window,
    p: _Profiles,
    centre: np.ndarray,
    sigma: float,
    read_var: float,
    shot_noise: float,
    prior: float | None,
    steps: int,
    aperture: float,
):
    """Saturated rows fitted again with the Gaussian averaged over each sample's `aperture`
    (`_integrated_gaussian`): the fit sees only their flanks, where the log-parabola of a Gaussian sampled at
    the samples' centres departs from it most (at sigma 0.8 px and 600 DN, 2.5 times the unclipped line's
    bound, against 1.6). Per row (background, amplitude, centre, sigma; in samples) by `steps` Gauss-Newton
    steps on the unsaturated samples, weighted as `_gauss_newton_step` weighs them, the background eliminated
    as there, each step limited as `_step_scale` limits it; from the log-parabola's fit (`centre`: samples
    from the window's centre) and the frame's `sigma`, the width held there within `prior` (relative; None:
    free). Returns (centre from the window's centre, sigma, the centre's variance), NaN where unsolved."""
    with np.errstate(all="ignore"):
        apex = p.theta[0] - p.theta[1] ** 2 / (4.0 * p.theta[2])  # the log-parabola's top, ln DN
        amplitude = np.where(np.isfinite(apex), np.exp(np.minimum(apex, 12.0)), 2.0 * win.saturation)
    background, width, centre = p.background.astype(np.float64), np.full(centre.shape, float(sigma)), centre.copy()
    held = 0.0 if prior is None else 1.0 / (prior * sigma) ** 2
    variance, ones = np.full(centre.shape, np.nan), np.ones(win.pixels.shape[1], np.float32)
    # Per pixel in float32, per row in float64 (as in _gauss_newton_step); the columns of the Jacobian for
    # (amplitude, centre, sigma) are (g, A dg/dc, A dg/ds): A scales their sums, not every pixel.
    for _ in range(steps):
        columns = np.stack(
            _integrated_gaussian(win.half, centre.astype(np.float32), width.astype(np.float32), aperture)
        )
        model = amplitude.astype(np.float32)[:, None] * columns[0]
        weight = win.mask / (read_var + shot_noise * np.maximum(model, 0.0))
        residual = win.pixels - background.astype(np.float32)[:, None] - model
        weighted = weight * columns
        scales = np.stack([np.ones_like(amplitude), amplitude, amplitude])
        w_sum, wr_sum = (weight @ ones).astype(np.float64), ((weight * residual) @ ones).astype(np.float64)
        u = (weighted @ ones).astype(np.float64) * scales
        share = win.free_background / w_sum
        normal = ((weighted[_ROW] * columns[_COLUMN]) @ ones).astype(np.float64) * scales[_ROW] * scales[_COLUMN]
        normal -= u[_ROW] * u[_COLUMN] * share
        rhs = ((weighted * residual) @ ones).astype(np.float64) * scales - u * (wr_sum * share)
        normal[5] += held
        rhs[2] += held * (sigma - width)
        with np.errstate(all="ignore"):
            step, inverse = _solve_symmetric_3x3(normal, rhs)
            d_background = (wr_sum - np.einsum("ij,ij->j", u, step)) * share
            widen = np.where(step[2] > 0, MAX_WIDTH_STEP - 1.0, 1.0 - 1.0 / MAX_WIDTH_STEP) * width
            scale = np.minimum(1.0, np.minimum(MAX_STEP_SIGMAS * width / np.abs(step[1]), widen / np.abs(step[2])))
        background = background + scale * d_background
        amplitude, centre, width = amplitude + scale * step[0], centre + scale * step[1], width + scale * step[2]
        variance = inverse[3]
    with np.errstate(invalid="ignore"):
        solved = (width > 0) & (amplitude > 0) & (variance > 0) & (np.abs(centre) <= win.half)
    return np.where(solved, centre, np.nan), np.where(solved, width, np.nan), np.where(solved, variance, np.nan)


def _saturated_profiles(win, p, position, fit, redo, read_var, shot_noise, aperture):
    """(position px, width px, position variance px^2) of the saturated rows `redo` (indices into `win`) by
    `_refit_saturated`, NaN where unsolved. The width it holds each row near is the frame's: the unsaturated
    rows', or where those are too few, the median of the free fits of up to SAMPLE_ROWS saturated rows."""
    rows = win.rows(redo)
    profiles = p.rows(redo)
    start = position[redo] - rows.centre
    # The log-parabola's width is the averaged Gaussian's with the sample's own variance, aperture^2 / 12, added.
    own = aperture * aperture * APERTURE_VARIANCE
    sigma = math.sqrt(max(fit.line_sigma**2 - own, MIN_INTEGRATED_SIGMA**2))
    if not fit.width_from_whole_rows:
        sample = _spread(np.arange(redo.size), SAMPLE_ROWS)
        free = _refit_saturated(
            rows.rows(sample),
            profiles.rows(sample),
            start[sample],
            sigma,
            read_var,
            shot_noise,
            None,
            FREE_WIDTH_STEPS,
            aperture,
        )[1]
        free = free[np.isfinite(free)]
        if free.size == 0:
            return np.full(redo.size, np.nan), np.full(redo.size, np.nan), np.full(redo.size, np.nan)
        sigma = max(_median(free), MIN_INTEGRATED_SIGMA)
    centre, width, variance = _refit_saturated(
        rows, profiles, start, sigma, read_var, shot_noise, WIDTH_PRIOR_SATURATED, SATURATED_STEPS, aperture
    )
    return rows.centre + centre, np.sqrt(width * width + own), variance


def _off_peak(line_sigma: float) -> float:
    """px: how far a fitted top may lie from its row's peak (MAX_OFF_PEAK, or a line sigma if wider)."""
    return max(MAX_OFF_PEAK, line_sigma) if np.isfinite(line_sigma) else MAX_OFF_PEAK


def _profile_position(win: _Window, p: _Profiles, peak_position: np.ndarray, line_sigma: float):
    """(position px, width px, position std px, whether the fit stands) per row. A fit stands with its top
    inside the window, within MAX_OFF_PEAK px or a line sigma of the row's peak (a top farther off is not the
    peak's: a line cut by the image's edge), with enough unsaturated pixels."""
    half = win.half
    x0 = parabola_vertex(p.a, p.b)
    position = win.centre + half * x0
    off_peak = _off_peak(line_sigma)
    with np.errstate(invalid="ignore", divide="ignore"):
        width = half * np.sqrt(-0.5 / p.a)
        var = _vertex_variance(p.a, p.b, p.cov[3], p.cov[4], p.cov[5])
        fitted = (
            (p.a < 0)
            & (np.abs(x0) <= 1.0)
            & (np.abs(position - peak_position) <= off_peak)
            & (var > 0)
            & (width < 2 * half)
            & (win.mask @ win.powers[:, 0] >= MIN_FIT_PIXELS)
        )
    return position, width, half * np.sqrt(np.where(fitted, var, np.inf)), fitted


def auto_window(line_sigma: float, plateau: float, across: int) -> int:
    """The fit window for a line of Gaussian sigma `line_sigma` px with a saturated plateau of `plateau`
    px: odd, spanning WINDOW_SIGMAS sigmas, or the plateau and flanks of FLANK_SIGMAS sigmas (at least
    FLANK_PIXELS px) beside it where that is wider (a narrow line's few flank pixels carry its saturated
    fit), within AUTO_WINDOW_RANGE and the image."""
    span = max(WINDOW_SIGMAS * line_sigma, plateau + 2.0 * max(FLANK_SIGMAS * line_sigma, FLANK_PIXELS))
    window = 2 * round(span / 2.0) + 1
    largest = min(AUTO_WINDOW_RANGE[1], _widest_window(across))
    return max(min(AUTO_WINDOW_RANGE[0], largest), min(window, largest))


def _widest_window(across: int) -> int:
    return across if across % 2 else across - 1


def _peaks(data: np.ndarray, saturation: int):
    """Per row: (brightest pixel's column, its value, saturated plateau length px, plateau centre px). A
    saturated top is a run of equal maxima; its centre (thesis: the mean of the tied positions) is the peak.
    The run's end is looked for PLATEAU_CHUNK px at a time, up to MAX_PLATEAU px: a search over the whole
    row cost 3 times the fit."""
    n_rows, n_cols = data.shape
    flat = data.reshape(-1)
    first = np.argmax(data, axis=1)
    value = flat[np.arange(n_rows) * n_cols + first]
    length = np.zeros(n_rows, np.int64)
    open_rows = np.nonzero(value >= saturation)[0]
    start = open_rows * n_cols + first[open_rows]
    row_end = open_rows * n_cols + n_cols - 1  # a run that reaches the image's edge ends there
    for offset in range(0, MAX_PLATEAU, PLATEAU_CHUNK):
        if open_rows.size == 0:
            break
        index = np.minimum(start[:, None] + np.arange(offset, offset + PLATEAU_CHUNK), row_end[:, None])
        run = flat[index] >= saturation
        ended = ~run.all(1)
        length[open_rows] = offset + np.where(ended, np.argmin(run, axis=1), PLATEAU_CHUNK)
        open_rows, start, row_end = open_rows[~ended], start[~ended], row_end[~ended]
    length = np.minimum(length, n_cols - first)
    return first, value, length, first + (np.maximum(length, 1) - 1) / 2.0


def _spread(rows: np.ndarray, count: int) -> np.ndarray:
    """Up to `count` of `rows`, evenly spread."""
    if rows.size <= count:
        return rows
    return rows[np.arange(count) * (rows.size - 1) // (count - 1)]


def _median(values: np.ndarray) -> float:
    """The median of a 1-D sample (the upper one of an even count)."""
    return _quantile(values, 0.5)


def _quantile(values: np.ndarray, q: float) -> float:
    """The sample's value at rank q (n - 1), rounded up: by a partition (np.median and np.percentile, in
    their generality, cost more than a fit step)."""
    k = math.ceil(q * (values.size - 1))
    return float(np.partition(values, k)[k])


def _rough_line_sigma(data, window_col, line_rows, saturation) -> float:
    """A first line width, px (NaN: no line), on up to WIDTH_ROWS rows with a line, in the widest window:
    from the full width at half maximum (the count of pixels above half the maximum; averaged over the
    line's sub-pixel phases, the width), or on a saturated row, whose maximum is not the line's, from the
    widths w at half and at an eighth of the top, sigma^2 = (w_8^2 - w_2^2) / (8 ln 4). The mean of the
    middle half of the rows (other peaks in the window, noise)."""
    rows = _spread(np.nonzero(line_rows)[0], WIDTH_ROWS)
    if rows.size == 0:
        return float("nan")
    n_cols = data.shape[1]
    wide = min(AUTO_WINDOW_RANGE[1], _widest_window(n_cols)) // 2
    centre = np.clip(window_col[rows], wide, n_cols - 1 - wide)
    pixels = data[rows[:, None], centre[:, None] + np.arange(-wide, wide + 1)].astype(np.float32)
    background = np.concatenate([pixels[:, :4], pixels[:, -4:]], axis=1).mean(1, keepdims=True)
    top = pixels.max(1, keepdims=True)
    signal, height = pixels - background, top - background
    at_half = (signal >= 0.5 * height).sum(1)
    at_eighth = (signal >= 0.125 * height).sum(1)
    from_two_levels = np.sqrt(np.maximum(at_eighth**2 - at_half**2, 1) / (8.0 * np.log(4.0)))
    sigma = np.where(top[:, 0] >= saturation, from_two_levels, at_half / (2.0 * np.sqrt(2.0 * np.log(2.0))))
    sigma = np.sort(sigma)
    return float(np.mean(sigma[len(sigma) // 4 : max(3 * len(sigma) // 4, 1)]))


def detect(image: np.ndarray, config: TrackerConfig | None = None, laser_off: np.ndarray | None = None) -> LinePoints:
    """The laser line's sub-pixel points in `image` (uint8 mono, RGB or Bayer), per row or column."""
    config = config or TrackerConfig()
    if config.channel == "bayer_rggb" and isinstance(image, np.ndarray) and image.ndim == 2:
        return _detect_on_red_sites(image, config, laser_off)
    plane = to_intensity(image, config.channel, laser_off)
    config.validate(plane.shape)
    return _detect_plane(plane, config, laser_off is not None, image.shape[:2], aperture=1.0)


def _detect_plane(plane: np.ndarray, config: TrackerConfig, clipped: bool, shape: tuple, aperture: float):
    """`detect` on an intensity plane (`clipped`: laser-off-subtracted) of a frame of `shape`, `config`
    validated; `aperture`: the fraction of the plane's pitch a sample covers (the saturated rows' refit)."""
    if config.scan == "columns":
        plane = plane.T
    n_rows, n_cols = plane.shape
    first, last = (
        (0, n_rows - 1) if not config.roi else (max(0, int(config.roi[0])), min(n_rows - 1, int(config.roi[1])))
    )
    rows = np.arange(first, last + 1)
    data = np.ascontiguousarray(plane[first : last + 1])
    peak_col, peak_val, plateau, plateau_centre = _peaks(data, config.saturation)

    noise, level = background_noise(data, peak_col, AUTO_WINDOW_RANGE[1] // 2, clipped)
    if config.read_noise == AUTO_READ_NOISE:
        read_noise_from = "measured: " + (
            "background pixels' excess over their median" if clipped else "differences of background pixels"
        )
        read_noise = noise
    else:
        read_noise, read_noise_from = float(config.read_noise), "configured"
    read_var = read_noise * read_noise
    threshold = max(config.min_peak, config.min_snr * read_noise)
    line_rows = peak_val - level >= threshold
    if config.reflections == "consistent":
        taken, second_col, second_val = _reflection_rows(data, peak_col, peak_val, line_rows)
        peak_col, peak_val = np.where(taken, second_col, peak_col), np.where(taken, second_val, peak_val)
        plateau, plateau_centre = np.where(taken, 0, plateau), np.where(taken, peak_col, plateau_centre)
    window_col = np.floor(plateau_centre).astype(np.int64)

    rough_sigma = _rough_line_sigma(data, window_col, line_rows, config.saturation)
    window, window_from = _choose_window(config, rough_sigma, plateau[line_rows], n_cols)
    half = window // 2
    # A configured noise stands alone (an image the caller prepared may have no background beside the line).
    local_noise = (
        np.maximum(row_noise(data, window_col, half, clipped), read_noise)
        if config.read_noise == AUTO_READ_NOISE
        else np.full(data.shape[0], read_noise)
    )
    line_rows &= peak_val - level >= config.min_snr * local_noise
    win = _Window.around(data, window_col, half, config.saturation)
    estimate = config.shot_noise == AUTO_SHOT_NOISE
    # Without a line to measure, the window says what width to start from.
    start_sigma = rough_sigma if np.isfinite(rough_sigma) else window / WINDOW_SIGMAS
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # rows without usable pixels: NaN, unfitted
        fit = _fit(
            win,
            read_var,
            None if estimate else float(config.shot_noise),
            start_sigma,
            line_rows,
            plateau,
            plateau_centre,
        )
    profiles, shot_noise = fit.profiles, fit.shot_noise
    if not estimate:
        shot_noise_from = "configured"
    elif fit.shot_noise_rows:
        shot_noise_from = f"estimated: residuals of {fit.shot_noise_rows} rows' fits against their signal"
    else:
        shot_noise_from = "default: no line to estimate it from"
    position, width, position_std, fitted = _profile_position(win, profiles, plateau_centre, fit.line_sigma)
    narrow = fit.line_sigma < INTEGRATED_BELOW_SIGMA
    redo = np.nonzero((plateau > 0) & fitted)[0] if narrow else np.zeros(0, int)
    if redo.size:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a step's singular rows: NaN
            again, again_width, again_var = _saturated_profiles(
                win, profiles, position, fit, redo, read_var, shot_noise, aperture
            )
            solved = np.isfinite(again) & (np.abs(again - plateau_centre[redo]) <= _off_peak(fit.line_sigma))
        position[redo[solved]], width[redo[solved]] = again[solved], again_width[solved]
        position_std[redo[solved]] = np.sqrt(again_var[solved])

    background = np.where(np.isfinite(profiles.background), profiles.background, level)
    height = peak_val - background
    saturated = plateau > 0
    valid = (height >= config.min_peak) & (height >= config.min_snr * local_noise) & (fitted | saturated)
    # Where the whole top is saturated and the flanks cannot carry a fit, the plateau's centre stands.
    position = np.where(fitted, position, plateau_centre)
    valid = supported(position, valid, half)
    position_std = np.where(valid, np.where(fitted, position_std, PLATEAU_CENTRE_STD), np.inf)
    quality = np.clip(height / (height + 10.0 * local_noise), 0, 1) * np.where(saturated, 0.5, 1.0) * fitted
    tuning = Tuning(window, fit.line_sigma, read_noise, shot_noise, window_from, read_noise_from, shot_noise_from)
    u, v = position.astype(np.float64), rows.astype(np.float64)
    if config.scan == "columns":
        u, v = v, u
    return LinePoints(
        u,
        v,
        height,
        np.where(fitted, width, 0.0),
        quality.astype(np.float32),
        valid,
        position_std,
        config.scan,
        shape,
        tuning,
    )


def _detect_on_red_sites(image: np.ndarray, config: TrackerConfig, laser_off: np.ndarray | None) -> LinePoints:
    """An RGGB mosaic's line, found on its red sites alone (every second row and column, from the first) and
    put back in the frame's pixels: a red site (i, j) is the frame's pixel (2i, 2j). Repeated to full size,
    each red value would stand twice in its row and its column: half the neighbours' differences would be 0
    (the noise read as none), a noise peak would find its copy in the next row (`supported`), and every
    point would lie half a pixel off. A configured window and ROI are the frame's pixels; the tuning is the
    red sites'. A red site covers half its pitch: the saturated rows' refit averages over half a red site."""
    config.validate(image.shape)
    red = _red_sites(image)
    if laser_off is not None:
        if not isinstance(laser_off, np.ndarray) or laser_off.shape != image.shape:
            got = getattr(laser_off, "shape", type(laser_off).__name__)
            raise TrackerError(f"the laser-off frame is {got}, the frame {image.shape}: give the same camera's mosaic")
        red = _minus_laser_off(red, _red_sites(laser_off))
    across = red.shape[1] if config.scan == "rows" else red.shape[0]
    if across < MIN_FIT_PIXELS:
        raise TrackerError(
            f"the Bayer frame has {across} red sites across the line (every second pixel); the fit needs "
            f"{MIN_FIT_PIXELS}"
        )
    roi = (math.ceil(config.roi[0] / 2), math.floor(config.roi[1] / 2)) if config.roi else ()
    if roi and roi[0] > roi[1]:
        raise TrackerError(f"roi {tuple(config.roi)} holds no row of red sites (the frame's even rows): widen it")
    window = config.window if config.window == AUTO_WINDOW else max(MIN_FIT_PIXELS, (config.window // 2) | 1)
    red_config = replace(config, channel="gray", window=min(window, _widest_window(across)), roi=roi)
    points = _detect_plane(red, red_config, laser_off is not None, image.shape[:2], aperture=0.5)
    tuning = points.tuning
    return replace(
        points,
        u=2.0 * points.u,
        v=2.0 * points.v,
        width=2.0 * points.width,
        position_std=2.0 * points.position_std,
        tuning=replace(tuning, window_from=f"{tuning.window_from}; in red sites (every second pixel)"),
    )


def _red_sites(mosaic: np.ndarray) -> np.ndarray:
    """The red sites of an RGGB mosaic: its even rows and columns."""
    return np.ascontiguousarray(mosaic[0::2, 0::2])


def _choose_window(config: TrackerConfig, rough_sigma: float, plateau: np.ndarray, across: int) -> tuple[int, str]:
    """(window px, where it came from): configured, or from the line's first width and the saturated
    plateau of the rows with a line (its 90th percentile: a few long plateaus do not widen every row's)."""
    if config.window != AUTO_WINDOW:
        return int(config.window), "configured"
    if not math.isfinite(rough_sigma):
        return min(WINDOW_WITHOUT_A_LINE, _widest_window(across)), "default: no line to measure"
    extra = _quantile(plateau, 0.9) if plateau.size and plateau.max() > 0 else 0.0
    source = f"{WINDOW_SIGMAS:g} x line sigma {rough_sigma:.2f} px (half maximum)"
    return auto_window(rough_sigma, extra, across), source + (f", saturated plateau {extra:.0f} px" if extra else "")


def running_median_of_rows(
    values: np.ndarray, valid: np.ndarray, size: int, rows: np.ndarray | None = None
) -> np.ndarray:
    """The median of `values` over the valid rows among the `size` (odd) centred on each of `rows` (a
    mask or indices; default every row); NaN where none is valid. (scipy's median_filter is undefined on
    NaN, which is how rows without a line would have to enter it.)"""
    if size < 1 or size % 2 == 0:
        raise ValueError(f"size {size}: give an odd number of rows")
    half = size // 2
    padded = np.pad(np.where(valid, values, np.nan).astype(np.float64), half, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "All-NaN slice": a stretch without a line
        return np.nanmedian(windows if rows is None else windows[rows], axis=1)


def _reflection_rows(data, peak_col, peak_val, line_rows):
    """(rows where to take the second peak, its column, its value): where a second peak (the strongest may
    be a reflection) lies nearer to the line of the neighbouring rows than the strongest one."""
    masked = data.copy()
    n = np.arange(data.shape[0])
    for k in range(-REFLECTION_SEPARATION, REFLECTION_SEPARATION + 1):
        masked[n, np.clip(peak_col + k, 0, data.shape[1] - 1)] = 0
    second = np.argmax(masked, axis=1)
    second_val = masked[n, second]
    take = line_rows & (second_val > 0.3 * (peak_val.astype(np.float64) + 1))
    # The line of the neighbouring rows (a reflection must span fewer than half of them), where it matters.
    reference = running_median_of_rows(peak_col, line_rows, REFLECTION_REFERENCE_ROWS, take)
    reference = np.where(np.isfinite(reference), reference, peak_col[take])
    take[take] = np.abs(second[take] - reference) + 2 < np.abs(peak_col[take] - reference)
    return take, second, second_val
