"""Benchmark of the laser line tracker (issues 4 and 15): the auto-tuned tracker (lprf_tracker.detect at its
defaults: window, read noise and shot noise measured on each frame) against, in the same run, the tracker as
it was before issue 15 (a fixed 9 px window, read-noise weights; a copy of it is kept here as
`fixed_window_baseline`), a plain 3-point parabola and, for speed, the centre of mass with a threshold (as Horus,
the Ciclop scanner's software, does). Frames are built analytically (lprf_tracker.synthetic: pixel-integrated
Gaussian, read noise and Poisson shot noise), independent of the simulator.

    source tools/env.sh && python bench/bench_tracker.py [--rows 4000] [--repeats 50] [--no-virtual]

(about 2.5 minutes here; --no-virtual leaves out the virtual LPRF frames: 1 minute). Measured (docs/benchmarks.md,
"Tracker"): 5 MP in 2.27 ms unsaturated and 2.35 ms saturated (min; fixed 9 px before: 1.58 and
5.07 ms); RMS/CRLB 0.98-1.04 over the whole grid (fixed 9 px: up to 4.21, 3-point parabola: up to 21.3).

- Speed: ms per 5 MP (2592x1944) frame on one core (numpy's argmax and reductions are single-threaded), a line
  of sigma 2 px at 150 DN (unsaturated) and at 400 DN (its top clipped at 255 over about 4 px); min and
  median over --repeats calls each, in runs of consecutive calls as a tracker makes them (`timing`).
- Accuracy: the grid of issue 15 (line sigma 0.8-5 px, peak 40-250 DN, read noise 1 and 4 DN, shot noise at 4
  and 40 electrons per DN, a 12 DN background), --rows rows per frame at every sub-pixel phase. RMS and bias
  against the true centres, and RMS/CRLB = sqrt(mean((error / bound)^2)) with each row's Cramer-Rao bound at
  its own phase. The auto-tuned tracker's choices are printed beside: window, line sigma, read noise and
  shot noise over the truth.
- Saturated lines: RMS over the bound of the same line unclipped, and over the bound of its unclipped pixels
  alone (what any estimator that leaves clipped pixels out can reach).
- Virtual LPRF frames (1296x972, table top, per-row truth; the auto-tuned tracker) and pixel locking."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from lprf_tracker import detect
from lprf_tracker.synthetic import crlb_position, gaussian_profile, line_frame

BACKGROUND = 12.0  # DN: read noise up to 4 DN stays clear of the clip at 0
PHASES = np.linspace(0.0, 1.0, 21)


def fixed_window_baseline(img, window=9, saturation=255):
    """The tracker before issue 15, at its defaults then: a least-squares parabola on the logarithm of the
    signal above the lower end pixel of a fixed window around the peak, weighted by I^2 / read noise^2,
    saturated pixels left out; the read noise from neighbouring-pixel differences."""
    half = window // 2
    n_rows, n_cols = img.shape
    peak_col = np.argmax(img, axis=1)
    peak_val = img[np.arange(n_rows), peak_col].astype(np.float32)
    sat_rows = np.nonzero(peak_val >= saturation)[0]
    if sat_rows.size:
        last = n_cols - 1 - np.argmax(img[sat_rows, ::-1] >= saturation, axis=1)
        peak_col[sat_rows] = (peak_col[sat_rows] + last) // 2
    centre = np.clip(peak_col, half, n_cols - 1 - half)
    offsets = np.arange(-half, half + 1)
    win = np.take_along_axis(img, centre[:, None] + offsets, axis=1).astype(np.float32)
    saturated = win >= saturation
    at_max = win == peak_val[:, None]
    plateau_centre = (at_max * offsets).sum(1) / np.maximum(at_max.sum(1), 1) + centre
    background = np.minimum(win[:, 0], win[:, -1])
    signal = win - background[:, None]
    height = peak_val - background
    step_r, step_c = max(1, n_rows // 100), max(2, n_cols // 50) | 1
    diff = img[::step_r, 1::step_c].astype(np.int16) - img[::step_r, 0:-1:step_c]
    noise = max(1.4826 * np.median(np.abs(diff - np.median(diff))) / np.sqrt(2.0), 0.5)
    usable = ~saturated & (signal > 0.5)
    w = np.where(usable, signal * signal / noise**2, 0.0)
    y = np.log(np.maximum(signal, 0.5))
    x = offsets.astype(np.float32)
    s0, s1, s2, s3, s4 = ((w * x**k).sum(1) for k in range(5))
    t0, t1, t2 = ((w * x**k * y).sum(1) for k in range(3))
    det = s4 * (s2 * s0 - s1 * s1) - s3 * (s3 * s0 - s1 * s2) + s2 * (s3 * s1 - s2 * s2)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (t2 * (s2 * s0 - s1 * s1) - s3 * (t1 * s0 - s1 * t0) + s2 * (t1 * s1 - s2 * t0)) / det
        b = (s4 * (t1 * s0 - t0 * s1) - t2 * (s3 * s0 - s1 * s2) + s2 * (s3 * t0 - s2 * t1)) / det
        x0 = -b / (2.0 * a)
    fitted = np.isfinite(x0) & (a < 0) & (np.abs(x0) <= half) & (usable.sum(1) >= 3)
    valid = (height >= 20.0) & (height >= 5.0 * noise) & (fitted | saturated.any(1))
    return np.where(fitted, centre + x0, plateau_centre), valid


def centre_of_mass(img, threshold=30, half=7):
    """Horus-style: pixels below the threshold dropped, centroid of a window around each row's peak."""
    data = np.where(img >= threshold, img, 0).astype(np.float32)
    peak = np.argmax(data, axis=1)
    cols = np.arange(img.shape[1])[None, :]
    weights = data * (np.abs(cols - peak[:, None]) <= half)
    total = weights.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (weights * cols).sum(1) / total, total > 0


def three_point_parabola(img):
    peak = np.clip(np.argmax(img, axis=1), 1, img.shape[1] - 2)
    r = np.arange(img.shape[0])
    left, mid, right = (img[r, peak + k].astype(np.float32) for k in (-1, 0, 1))
    denom = left - 2 * mid + right
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = 0.5 * (left - right) / denom
    ok = (denom < 0) & (np.abs(shift) <= 1)
    return peak + np.where(ok, shift, 0.0), mid > 0


def auto_tuned(img):
    r = detect(img)
    return r.u, r.valid


METHODS = {
    "auto-tuned": auto_tuned,
    "fixed 9 px (before)": fixed_window_baseline,
    "3-point parabola": three_point_parabola,
}
SPEED = {
    **METHODS,
    "centre of mass (Horus)": centre_of_mass,
    "numpy row argmax": lambda img: (np.argmax(img, axis=1), None),
}


def frame(sigma, amplitude, read_noise, electrons_per_dn, rows, width=640, seed=1):
    """A line at every sub-pixel phase (random per row, on a slow tilt) and its true centres."""
    rng = np.random.default_rng(seed)
    centres = width / 2 + rng.uniform(-0.5, 0.5, rows) + np.linspace(-20, 20, rows)
    return line_frame(
        rows,
        width,
        centres,
        sigma,
        amplitude,
        background=BACKGROUND,
        noise=read_noise,
        seed=seed,
        electrons_per_dn=electrons_per_dn,
    ), centres


def row_bounds(sigma, amplitude, read_noise, electrons_per_dn, centres, unclipped_only=False):
    """Each row's Cramer-Rao bound at its sub-pixel phase (read noise with quantisation, shot noise on line and
    background); `unclipped_only`: from the pixels whose noise-free value stays 2 sigma below 255."""
    read = np.hypot(read_noise, 1 / np.sqrt(12))
    if not unclipped_only:
        bounds = [
            crlb_position(
                sigma, amplitude, read, p, half_width=40, electrons_per_dn=electrons_per_dn, background=BACKGROUND
            )
            for p in PHASES
        ]
    else:
        x = np.arange(-40, 41, dtype=np.float64)
        s = np.sqrt(2.0) * sigma
        bounds = []
        for p in PHASES:
            derivative = amplitude * (np.exp(-(((x - 0.5 - p) / s) ** 2)) - np.exp(-(((x + 0.5 - p) / s) ** 2)))
            value = BACKGROUND + gaussian_profile(x, p, sigma, amplitude)
            variance = read**2 + value / electrons_per_dn
            kept = value + 2 * np.sqrt(variance) < 255
            bounds.append(1.0 / np.sqrt(np.sum(derivative[kept] ** 2 / variance[kept])))
    return np.interp(centres % 1.0, PHASES, bounds)


def measure(u, ok, centres, bounds):
    """(RMS px, bias px, RMS/CRLB, fraction found) of the points found."""
    use = ok & np.isfinite(u)
    if not use.any():
        return float("nan"), float("nan"), float("nan"), 0.0
    e = (u - centres)[use]
    return (
        float(np.sqrt(np.mean(e**2))),
        float(np.mean(e)),
        float(np.sqrt(np.mean((e / bounds[use]) ** 2))),
        float(use.mean()),
    )


def timing(repeats, block=4):
    """ms per frame as a tracker runs, frame after frame: each method called `block` times in a row on a
    frame, the first call not counted (the caches and the allocator then hold what another method left),
    the methods and frames in turn until each has `repeats` counted calls (so that the machine's other load
    falls on each alike); the slow centre of mass with a fifth of them."""
    h, w = 1944, 2592
    centres = w / 2 + np.linspace(0, 30, h) + 0.3
    frames = {
        "unsaturated": line_frame(h, w, centres, 2.0, 150.0, background=BACKGROUND, noise=2.0, electrons_per_dn=10.0),
        "saturated": line_frame(h, w, centres, 2.0, 400.0, background=BACKGROUND, noise=2.0, electrons_per_dn=10.0),
        # A narrow saturated line: the pixel-integrated refit of its rows runs (under 1.8 px only).
        "saturated 1 px": line_frame(
            h, w, centres, 1.0, 400.0, background=BACKGROUND, noise=2.0, electrons_per_dn=10.0
        ),
    }
    times = {(f, m): [] for f in frames for m in SPEED}
    for rounds, methods in (
        (repeats, [m for m in SPEED if m != "centre of mass (Horus)"]),
        (max(1, repeats // 5), ["centre of mass (Horus)"]),
    ):
        for _ in range(-(-rounds // (block - 1))):
            for f, img in frames.items():
                for m in methods:
                    for call in range(block):
                        t0 = time.perf_counter()
                        SPEED[m](img)
                        if call:
                            times[f, m].append((time.perf_counter() - t0) * 1000)
    return frames, times


def grid(rows):
    for sigma in (0.8, 1.5, 2.5, 3.5, 5.0):
        for amplitude in (40.0, 100.0, 250.0):
            for read_noise in (1.0, 4.0):
                for electrons_per_dn in (4.0, 40.0):
                    yield sigma, amplitude, read_noise, electrons_per_dn


def virtual_lprf_accuracy(scale=0.5):
    """The auto-tuned tracker on virtual LPRF frames (table scene, one line per row) against their ground
    truth. The CRLB takes the truth's line width and peak, and the sensor's read, shot and quantisation noise."""
    from lprf_sim import Renderer, Rig, scene as scenes

    base = Rig().scaled(scale).with_overrides({"sensor.optics_blur_px": 0.0, "sensor.ambient_dn": 20})
    probe = Renderer(base).render(scenes.table_scene(), 0.0, noise=False).truth["line"]
    px_per_sheet_sigma = np.median(probe["sigma_px"]) / base.laser.sigma
    rows = []
    for sigma_px in (1.0, 2.0, 4.0):
        for peak in (60.0, 150.0, 240.0):
            for read in (0.8, 3.0):
                rig = base.with_overrides({"laser.sigma": sigma_px / px_per_sheet_sigma, "sensor.read_noise_dn": read})
                # peak_dn is for a white surface facing the diode; scale it to the table's albedo and incidence.
                first = Renderer(rig).render(scenes.table_scene(), 0.0, noise=False).truth["line"]
                rig = rig.with_overrides({"laser.peak_dn": rig.laser.peak_dn * peak / np.median(first["laser_dn"])})
                shot = Renderer(rig).render(scenes.table_scene(), 0.0, seed=int(sigma_px * 100 + peak + read))
                truth = shot.truth["line"]
                v = np.array(truth["v"], int)
                gain = rig.sensor.electrons_per_dn
                r = detect(shot.image)
                # Rows whose profile reaches the table's rim are cut, not Gaussian: the bound does not apply;
                # nor to rows whose noise-free peak comes within 3 noise sigmas of 255.
                whole = np.array(truth["edge_clearance_px"]) > 3 * np.array(truth["sigma_px"]) + 1
                centre = np.rint(truth["u"]).astype(int)
                peak_dn = np.max(
                    [shot.radiance[v, np.clip(centre + k, 0, shot.radiance.shape[1] - 1)] for k in (-1, 0, 1)], axis=0
                )
                whole &= peak_dn + 3 * np.sqrt(read**2 + peak_dn / gain) < 255
                ok = r.valid[v] & whole
                e = (r.u[v] - np.array(truth["u"]))[ok]
                background = 20 * 0.6 + rig.sensor.black_level_dn  # the table under ambient light
                bounds = np.array(
                    [
                        crlb_position(
                            w, a, np.hypot(read, 1 / np.sqrt(12)), u % 1.0, electrons_per_dn=gain, background=background
                        )
                        for w, a, u in zip(
                            np.array(truth["sigma_px"])[ok], np.array(truth["laser_dn"])[ok], np.array(truth["u"])[ok]
                        )
                    ]
                )
                rows.append(
                    (
                        float(np.median(truth["sigma_px"])),
                        float(np.median(truth["laser_dn"])),
                        read,
                        float(np.sqrt(np.mean(e**2))),
                        float(np.mean(e)),
                        float(np.sqrt(np.mean((e / bounds) ** 2))),
                        r.tuning.window,
                        r.tuning.shot_noise * gain,
                    )
                )
    return rows


def pixel_locking(sigma=1.0, amplitude=180.0):
    phases = np.linspace(-0.5, 0.5, 101)
    img = line_frame(len(phases), 200, 100 + phases, sigma, amplitude, noise=0.0)
    return phases, {
        name: method(img)[0] - (100 + phases)
        for name, method in {**METHODS, "centre of mass (Horus)": centre_of_mass}.items()
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--rows", type=int, default=4000, help="rows per accuracy frame")
    parser.add_argument("--repeats", type=int, default=50, help="timed calls per method and frame")
    parser.add_argument("--no-virtual", action="store_true", help="leave out the virtual LPRF frames")
    parser.add_argument("--plot", default="out/pixel_locking.png")
    args = parser.parse_args()

    print(
        "Speed, ms per 2592x1944 frame on one core (sigma 2 px; saturated: 400 DN, clipped over ~4 px; saturated 1 px:"
        " sigma 1 px, 400 DN, clipped over ~2 px)"
    )
    print(f"{'method':26s} {'frame':15s} {'min':>7s} {'median':>7s}")
    frames, times = timing(args.repeats)
    for (f, m), t in times.items():
        print(f"{m:26s} {f:15s} {min(t):7.2f} {np.median(t):7.2f}")
    tuning = {f: detect(img).tuning for f, img in frames.items()}
    for f, t in tuning.items():
        print(f"  auto-tuned on the {f} frame: window {t.window} px ({t.window_from})")

    print(
        f"\nAccuracy, {args.rows} rows per case at every sub-pixel phase, {BACKGROUND:g} DN background, Poisson shot "
        "noise"
    )
    print(
        "(RMS px, bias px, RMS/CRLB; auto-tuned choices: window px, line sigma / truth, read noise / truth, shot "
        "noise / truth)"
    )
    header = "".join(f" | {name:^26s}" for name in METHODS)
    print(
        f"{'sigma':>5s} {'peak':>4s} {'read':>4s} {'e/DN':>4s}{header} | {'win':>3s} {'sig':>5s} {'rdn':>5s} "
        f"{'shot':>5s}"
    )
    worst = {name: 0.0 for name in METHODS}
    for sigma, amplitude, read_noise, electrons_per_dn in grid(args.rows):
        img, centres = frame(sigma, amplitude, read_noise, electrons_per_dn, args.rows)
        bounds = row_bounds(sigma, amplitude, read_noise, electrons_per_dn, centres)
        cells = ""
        for name, method in METHODS.items():
            rms, bias, ratio, _ = measure(*method(img), centres, bounds)
            worst[name] = max(worst[name], ratio)
            cells += f" | {rms:8.4f} {bias:+8.4f} {ratio:7.2f}"
        t = detect(img).tuning
        truth_noise = np.sqrt(read_noise**2 + 1 / 12 + BACKGROUND / electrons_per_dn)
        print(
            f"{sigma:5.1f} {amplitude:4.0f} {read_noise:4.0f} {electrons_per_dn:4.0f}{cells} | {t.window:3d} "
            f"{t.line_sigma_px / np.hypot(sigma, np.sqrt(1 / 12)):5.3f} {t.read_noise_dn / truth_noise:5.3f} "
            f"{t.shot_noise * electrons_per_dn:5.2f}"
        )
    print("largest RMS/CRLB over the grid: " + ", ".join(f"{name} {ratio:.2f}" for name, ratio in worst.items()))

    print(
        "\nSaturated lines (read noise 1 DN, 10 e/DN): fraction of rows found, RMS px, RMS / the unclipped line's CRLB,"
        " RMS / the CRLB of its unclipped pixels"
    )
    print(f"{'sigma':>5s} {'peak':>5s} {'clipped px':>10s}" + "".join(f" | {name:^30s}" for name in list(METHODS)[:2]))
    for sigma in (0.8, 1.0, 1.5, 2.0, 2.5, 3.5, 5.0):
        for amplitude in (400.0, 600.0, 1000.0):
            img, centres = frame(sigma, amplitude, 1.0, 10.0, args.rows // 2)
            whole = row_bounds(sigma, amplitude, 1.0, 10.0, centres)
            clipped = row_bounds(sigma, amplitude, 1.0, 10.0, centres, unclipped_only=True)
            cells = ""
            for name in list(METHODS)[:2]:
                u, ok = METHODS[name](img)
                rms, _, ratio, found = measure(u, ok, centres, whole)
                cells += f" | {found:5.3f} {rms:8.4f} {ratio:6.2f} {measure(u, ok, centres, clipped)[2]:6.2f}"
            print(f"{sigma:5.1f} {amplitude:5.0f} {(img == 255).sum(1).mean():10.1f}{cells}")

    if not args.no_virtual:
        print(
            "\nAuto-tuned on virtual LPRF frames (1296x972, table top, per-row truth, shot + read noise; rows with\n"
            "whole, unsaturated profiles; the CRLB per row for its own width, peak and phase)"
        )
        print(
            f"{'sigma':>6s} {'peak':>6s} {'read':>5s} {'RMS px':>8s} {'bias px':>8s} {'RMS/CRLB':>9s} {'window':>6s} "
            f"{'shot/truth':>10s}"
        )
        for sigma, amp, read, rms, bias, ratio, window, shot in virtual_lprf_accuracy():
            print(f"{sigma:6.2f} {amp:6.0f} {read:5.1f} {rms:8.4f} {bias:+8.4f} {ratio:9.2f} {window:6d} {shot:10.2f}")

    phases, bias = pixel_locking()
    print("\nPixel locking (noise-free, sigma 1 px): the largest |bias| over sub-pixel phase")
    for name, b in bias.items():
        print(f"{name:26s} {np.nanmax(np.abs(b)):8.4f} px")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, b in bias.items():
        ax.plot(phases, b, label=name)
    ax.set_xlabel("sub-pixel phase of the true centre (px)")
    ax.set_ylabel("bias (px)")
    ax.set_title("Pixel locking, sigma = 1 px, noise-free")
    ax.grid(True)
    ax.legend()
    Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.plot, dpi=100)
    print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
