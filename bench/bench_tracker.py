"""Benchmark of the laser line tracker (issue 4) against two peers on the same frames: the centre of mass
with a threshold and a window around the peak (as Horus, the Ciclop scanner's software, does) and a plain
3-point parabola. Frames are built analytically (lprf_tracker.synthetic), independent of the simulator.

    source tools/env.sh && python bench/bench_tracker.py [--plot out/pixel_locking.png]

Speed: one core (numpy's argmax and reductions are single-threaded). Accuracy: RMS and bias against the
true centres, and RMS over the Cramer-Rao lower bound for the same width, amplitude and noise."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from lprf_tracker import TrackerConfig, detect
from lprf_tracker.synthetic import crlb_position, line_frame


def centre_of_mass(img, threshold=30, half=7):
    """Horus-style: pixels below the threshold dropped, centroid of a window around each row's peak."""
    data = np.where(img >= threshold, img, 0).astype(np.float32)
    peak = np.argmax(data, axis=1)
    cols = np.arange(img.shape[1])[None, :]
    mask = np.abs(cols - peak[:, None]) <= half
    weights = data * mask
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


def lprf(img, sigma):
    r = detect(img, TrackerConfig(window=2 * int(np.ceil(2.5 * sigma)) + 1))
    return r.u, r.valid


METHODS = {"lprf (log-parabola LSQ)": lprf, "centre of mass (Horus)": lambda img, s: centre_of_mass(img),
           "3-point parabola": lambda img, s: three_point_parabola(img)}


def speckled(img, centres, sigma, contrast, seed):
    """Multiplicative, spatially correlated speckle on the laser light (not on the background)."""
    rng = np.random.default_rng(seed)
    f = ndimage.gaussian_filter(rng.standard_normal(img.shape), 1.5) + 1j * ndimage.gaussian_filter(rng.standard_normal(img.shape), 1.5)
    s = np.abs(f) ** 2
    s /= s.mean()
    laser = img.astype(np.float64) - 5.0
    return np.clip(np.rint(5.0 + laser * ((1 - contrast) + contrast * s)), 0, 255).astype(np.uint8)


def timing(shape, repeats):
    h, w = shape
    img = line_frame(h, w, w / 2 + np.linspace(0, 30, h) + 0.3, 2.0, 150.0, noise=2.0)
    out = {}
    for name, method in METHODS.items():
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            method(img, 2.0)
            times.append((time.perf_counter() - t0) * 1000)
        out[name] = (min(times), float(np.median(times)))
    out["baseline: numpy row argmax"] = (lambda t: (min(t), float(np.median(t))))(
        [(lambda t0: (np.argmax(img, axis=1), (time.perf_counter() - t0) * 1000)[1])(time.perf_counter()) for _ in range(repeats)])
    return out


def accuracy(sigma, amplitude, noise, speckle, rows=2000, seed=1):
    rng = np.random.default_rng(seed)
    centres = 300 + rng.uniform(0, 1, rows)
    img = line_frame(rows, 640, centres, sigma, amplitude, noise=noise, seed=seed)
    if speckle:
        img = speckled(img, centres, sigma, speckle, seed)
    bound = np.mean([crlb_position(sigma, amplitude, np.hypot(noise, 1 / np.sqrt(12)), p) for p in np.linspace(0, 1, 11)])
    out = {}
    for name, method in METHODS.items():
        u, ok = method(img, sigma)
        e = (u - centres)[ok & np.isfinite(u)]
        out[name] = (float(np.sqrt(np.mean(e ** 2))), float(np.mean(e)), float(np.sqrt(np.mean(e ** 2)) / bound), ok.mean())
    return out


def virtual_lprf_accuracy(scale=0.5):
    """The same measures on virtual LPRF frames (table scene, one line per row) against their ground truth.
    The CRLB takes the truth's line width and peak, and the sensor's read, shot and quantisation noise."""
    from lprf_camera.sim import Renderer, Rig, scene as scenes
    base = Rig().scaled(scale).with_overrides({"sensor.optics_blur_px": 0.0, "sensor.ambient_dn": 20})
    probe = Renderer(base).render(scenes.table_scene(), 0.0, noise=False).truth["line"]
    px_per_sheet_sigma = np.median(probe["sigma_px"]) / base.laser.sigma
    rows = []
    for sigma_px in (1.0, 2.0, 4.0):
        for peak in (60.0, 150.0, 240.0):
            for read, speckle in ((0.8, 0.0), (3.0, 0.0), (0.8, 0.5)):
                rig = base.with_overrides({"laser.sigma": sigma_px / px_per_sheet_sigma, "sensor.read_noise_dn": read,
                                           "laser.speckle_contrast": speckle})
                # peak_dn is for a white surface facing the diode; scale it to the table's albedo and incidence.
                first = Renderer(rig).render(scenes.table_scene(), 0.0, noise=False).truth["line"]
                rig = rig.with_overrides({"laser.peak_dn": rig.laser.peak_dn * peak / np.median(first["laser_dn"])})
                frame = Renderer(rig).render(scenes.table_scene(), 0.0, seed=int(sigma_px * 100 + peak + read))
                truth = frame.truth["line"]
                v = np.array(truth["v"], int)
                gain = rig.sensor.electrons_per_dn
                r = detect(frame.image, TrackerConfig(window=2 * int(np.ceil(2.5 * sigma_px)) + 1, shot_noise=1 / gain))
                # Rows whose profile reaches the table's rim are cut, not Gaussian: the bound does not apply.
                whole = np.array(truth["edge_clearance_px"]) > 3 * np.array(truth["sigma_px"]) + 1
                # The bound is for unsaturated profiles: rows whose noise-free peak comes within 3 noise sigmas
                # of 255 are counted apart (the tracker leaves their clipped pixels out of the fit).
                centre = np.rint(truth["u"]).astype(int)
                peak_dn = np.max([frame.radiance[v, np.clip(centre + k, 0, frame.radiance.shape[1] - 1)] for k in (-1, 0, 1)], axis=0)
                unsaturated = peak_dn + 3 * np.sqrt(read ** 2 + peak_dn / gain) < 255
                error = r.u[v] - np.array(truth["u"])
                clipped = r.valid[v] & whole & ~unsaturated
                rms_saturated = float(np.sqrt(np.mean(error[clipped] ** 2))) if clipped.any() else float("nan")
                whole &= unsaturated
                ok = r.valid[v] & whole
                e = error[ok]
                amp = float(np.median(truth["laser_dn"]))
                background = 20 * 0.6 + rig.sensor.black_level_dn  # the table under ambient light
                # The bound of each row, for its own width, peak and sub-pixel phase (the line's brightness
                # varies along it); RMS/CRLB = sqrt(mean((error / bound)^2)).
                bounds = np.array([crlb_position(w, a, np.hypot(read, 1 / np.sqrt(12)), u % 1.0,
                                                 electrons_per_dn=gain, background=background)
                                   for w, a, u in zip(np.array(truth["sigma_px"])[ok], np.array(truth["laser_dn"])[ok],
                                                      np.array(truth["u"])[ok])])
                rms = float(np.sqrt(np.mean(e ** 2)))
                ratio = float(np.sqrt(np.mean((e / bounds) ** 2)))
                rows.append((float(np.median(truth["sigma_px"])), amp, read, speckle, rms, float(np.mean(e)), ratio,
                             ok.sum() / whole.sum(), int((~whole).sum()), int((~unsaturated).sum()), rms_saturated))
    return rows


def pixel_locking(sigma=1.0, amplitude=180.0):
    phases = np.linspace(-0.5, 0.5, 101)
    img = line_frame(len(phases), 200, 100 + phases, sigma, amplitude, noise=0.0)
    return phases, {name: method(img, sigma)[0] - (100 + phases) for name, method in METHODS.items()}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--plot", default="out/pixel_locking.png")
    args = parser.parse_args()

    print("Speed (ms per frame, one core)")
    print(f"{'method':30s} {'frame':>10s} {'min':>8s} {'median':>8s} {'frames/s':>9s}")
    for shape in ((1944, 2592), (480, 640)):
        for name, (lo, med) in timing(shape, args.repeats).items():
            print(f"{name:30s} {shape[1]:>4d}x{shape[0]:<5d} {lo:8.2f} {med:8.2f} {1000 / med:9.0f}")

    print("\nAccuracy (2000 rows per case, random sub-pixel phase; CRLB for the width, amplitude and noise)")
    print(f"{'sigma':>5s} {'peak':>5s} {'noise':>5s} {'speckle':>7s}  {'method':30s} {'RMS px':>8s} {'bias px':>8s} {'RMS/CRLB':>9s}")
    for sigma in (1.0, 2.0, 4.0):
        for amplitude in (60.0, 150.0, 240.0, 400.0):
            for noise, speckle in ((1.0, 0.0), (3.0, 0.0), (1.0, 0.5)):
                for name, (rms, bias, ratio, found) in accuracy(sigma, amplitude, noise, speckle).items():
                    print(f"{sigma:5.1f} {amplitude:5.0f} {noise:5.1f} {speckle:7.1f}  {name:30s} {rms:8.4f} {bias:+8.4f} {ratio:9.2f}")

    print("\nAccuracy on virtual LPRF frames (1296x972, table top, ground truth per row; lprf's detect)")
    print("('out': rows left out because their profile reaches the table's rim within 3 sigma + 1 px or its noise-free\n"
          " peak is within 3 noise sigmas of 255, 'sat' of them -- the bound is for whole, unsaturated profiles; the\n"
          " saturated rows' own RMS is the last column)")
    print(f"{'sigma':>6s} {'peak':>6s} {'read':>5s} {'speckle':>7s} {'RMS px':>8s} {'bias px':>8s} {'RMS/CRLB':>9s} {'found':>6s} {'out':>4s} {'sat':>4s} {'RMS sat':>8s}")
    for sigma, amp, read, speckle, rms, bias_, ratio, found, out, sat, rms_sat in virtual_lprf_accuracy():
        print(f"{sigma:6.2f} {amp:6.0f} {read:5.1f} {speckle:7.1f} {rms:8.4f} {bias_:+8.4f} {ratio:9.2f} {found:6.2f} {out:4d} {sat:4d} {rms_sat:8.4f}")

    phases, bias = pixel_locking()
    print("\nPixel locking (noise-free, sigma 1 px): the largest |bias| over sub-pixel phase")
    for name, b in bias.items():
        print(f"{name:30s} {np.nanmax(np.abs(b)):8.4f} px")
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
