"""lprf_tracker.detect on frames with known lines built independently of the simulator."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from lprf_tracker import TrackerConfig, TrackerError, detect
from lprf_tracker.synthetic import crlb_position, line_frame


def window_for(sigma):
    return 2 * int(np.ceil(2.5 * sigma)) + 1


@pytest.mark.parametrize("sigma", [1.0, 1.5, 2.5, 4.0])
def test_noise_free_bias_within_0_02_px_at_every_phase(sigma):
    phases = np.linspace(0, 1, 41)
    centres = 300 + phases
    img = line_frame(len(centres), 640, centres, sigma, 180.0, noise=0.0)
    r = detect(img, TrackerConfig(window=window_for(sigma), min_snr=0))
    assert r.valid.all()
    assert np.max(np.abs(r.u - centres)) <= 0.02


@settings(max_examples=25, deadline=None)
@given(sigma=st.floats(1.0, 4.0), amplitude=st.floats(60, 240), noise=st.floats(0.5, 4.0), seed=st.integers(0, 99))
def test_accuracy_near_the_cramer_rao_bound(sigma, amplitude, noise, seed):
    rng = np.random.default_rng(seed)
    centres = 200 + rng.uniform(0, 1, 800) + np.linspace(0, 40, 800)
    img = line_frame(800, 400, centres, sigma, amplitude, noise=noise, seed=seed)
    r = detect(img, TrackerConfig(window=window_for(sigma)))
    assert r.valid.mean() > 0.99
    err = r.u[r.valid] - centres[r.valid]
    bound = crlb_position(sigma, amplitude, np.hypot(noise, 1 / np.sqrt(12)))  # read noise and quantisation
    assert np.sqrt(np.mean(err ** 2)) <= 1.6 * bound + 0.01
    assert r.width[r.valid].mean() == pytest.approx(np.hypot(sigma, np.sqrt(1 / 12)), rel=0.2)


def test_saturated_line_uses_the_flanks():
    centres = 100 + np.linspace(0, 1, 50)
    img = line_frame(50, 200, centres, 3.0, 600.0)  # the top of the profile clips at 255
    assert (img == 255).sum(1).min() >= 3
    r = detect(img, TrackerConfig(window=15))
    assert r.valid.all() and np.max(np.abs(r.u - centres)) < 0.05


def test_all_black_gives_no_points_and_no_error():
    r = detect(np.zeros((480, 640), np.uint8))
    assert r.u.shape == (480,) and not r.valid.any() and len(r.found().u) == 0


def test_rows_without_line_are_rejected_by_snr():
    centres = np.full(100, 320.3)
    img = line_frame(100, 640, centres, 2.0, 120.0, noise=2.0)
    img[50:] = line_frame(50, 640, centres[:50], 2.0, 0.0, noise=2.0, seed=3)  # no laser below row 50
    r = detect(img)
    assert r.valid[:50].all() and not r.valid[50:].any()


def test_columns_scan_and_roi():
    centres = 200 + np.linspace(0, 2, 640)
    img = line_frame(640, 480, centres, 2.0, 150.0).T.copy()  # a horizontal line: one point per column
    r = detect(img, TrackerConfig(scan="columns", window=11, roi=(100, 399)))
    assert len(r.u) == 300 and np.allclose(r.u, np.arange(100, 400))
    assert np.max(np.abs(r.v - centres[100:400])) < 0.02


def test_reflection_consistent_with_neighbours():
    centres = 300 + np.linspace(0, 3, 200)
    img = line_frame(200, 640, centres, 2.0, 120.0, noise=1.0)
    ghost = line_frame(10, 640, np.full(10, 500.0), 2.0, 200.0)  # a brighter reflection on 10 rows
    img[100:110] = np.maximum(img[100:110], ghost)
    strongest = detect(img, TrackerConfig(window=11))
    assert np.all(np.abs(strongest.u[100:110] - 500) < 0.5)
    consistent = detect(img, TrackerConfig(window=11, reflections="consistent"))
    assert np.max(np.abs(consistent.u[100:110] - centres[100:110])) < 0.3


def test_colour_bayer_and_laser_off():
    centres = 150 + np.linspace(0, 1, 60)
    red = line_frame(60, 300, centres, 2.0, 150.0)
    rgb = np.stack([red, np.full_like(red, 40), np.full_like(red, 40)], axis=-1)
    assert np.max(np.abs(detect(rgb, TrackerConfig(window=11)).u - centres)) < 0.02
    ambient = np.full_like(red, 60)
    with_ambient = np.clip(red.astype(int) + 60, 0, 255).astype(np.uint8)
    r = detect(with_ambient, TrackerConfig(window=11), laser_off=ambient)
    assert np.max(np.abs(r.u - centres)) < 0.05
    bayer = np.zeros_like(red)
    bayer[0::2, 0::2] = red[0::2, 0::2]
    r = detect(bayer, TrackerConfig(window=11, channel="bayer_rggb"))
    assert np.median(np.abs(r.u[r.valid] - centres[r.valid])) < 0.6


@pytest.mark.parametrize("image, config, message", [
    (np.zeros((0, 10), np.uint8), TrackerConfig(), "empty"),
    (np.zeros((10, 10), np.float32), TrackerConfig(), "8-bit"),
    (np.zeros((10, 10, 4), np.uint8), TrackerConfig(), "3 channels"),
    (np.zeros((10, 8), np.uint8), TrackerConfig(window=9), "wider than the image"),
    (np.zeros((10, 10), np.uint8), TrackerConfig(window=4), "odd"),
    (np.zeros((10, 10), np.uint8), TrackerConfig(scan="diagonal"), "rows or columns"),
])
def test_bad_input_gets_a_clear_error(image, config, message):
    with pytest.raises(TrackerError, match=message):
        detect(image, config)
