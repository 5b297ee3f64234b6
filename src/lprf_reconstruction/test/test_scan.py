"""The scan core: step plans, filters, the accumulated cloud and the double-coverage merge."""

import json
import math

import numpy as np
import pytest

from lprf.cli import main as lprf_main
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import CLOUD_DTYPE, ReconstructionError, cloud_array
from lprf_reconstruction.ply import read_ply
from lprf_reconstruction.scan import (
    Filters,
    ScanCloud,
    ScanJournal,
    merge_double_coverage,
    recover_journal,
    step_angles,
)
from lprf_sim import scene as scenes


def test_step_plans_cover_the_range_and_refuse_nonsense():
    assert np.allclose(np.degrees(step_angles(0, math.radians(90), math.radians(30))), [0, 30, 60, 90])
    # A step that does not divide the range: the last one is shortened, the end is reached.
    assert np.allclose(np.degrees(step_angles(0, math.radians(100), math.radians(30))), [0, 30, 60, 90, 100])
    assert np.allclose(np.degrees(step_angles(math.radians(90), 0, math.radians(45))), [90, 45, 0])
    # A full turn ends where it began: that pose is not taken twice.
    assert np.allclose(np.degrees(step_angles(0, 2 * math.pi, math.radians(90))), [0, 90, 180, 270])
    for args, words in (
        ((0, 1, 0), "positive step"),
        ((1, 1, 0.1), "nothing to scan"),
        ((0, math.nan, 0.1), "finite"),
        ((0, 100, 1e-6), "at most"),
    ):
        with pytest.raises(ReconstructionError, match=words):
            step_angles(*args)


def test_filters_validate_and_keep_the_volume():
    with pytest.raises(ReconstructionError, match="both"):
        Filters(volume_radius=0.1)
    with pytest.raises(ReconstructionError, match="positive"):
        Filters(volume_radius=-0.1, volume_height=0.1)
    points = np.array([[0.0, 0.0, 0.05], [0.2, 0.0, 0.05], [0.0, 0.0, 0.0002], [0.0, 0.0, 0.3], [np.nan, 0, 0]])
    assert Filters(0.15, 0.2, 0.001).keep(points).tolist() == [True, False, False, False, False]
    assert Filters().keep(points).tolist() == [True, True, True, True, False]


def test_merge_averages_the_surface_seen_twice_and_keeps_the_rest():
    rng = np.random.default_rng(1)
    surface = rng.uniform(-0.05, 0.05, (2000, 3)) * [1, 1, 0]
    first = surface + rng.normal(0, 1e-4, surface.shape)
    again = surface + rng.normal(0, 1e-4, surface.shape)
    elsewhere = surface[:100] + [0, 0, 0.02]  # the second half-turn also sees new surface
    cloud = ScanCloud("lprf_table")
    cloud.add(cloud_array(first, np.ones(len(first)), 0.1), 0.1)
    cloud.add(cloud_array(np.vstack([again, elsewhere]), np.ones(len(again) + 100), 0.1 + math.pi), 0.1 + math.pi)
    merged, count = merge_double_coverage(cloud.records(), 0.001)
    assert count == len(again) and len(merged) == len(first) + len(elsewhere)
    xyz = np.column_stack([merged["x"], merged["y"], merged["z"]])[: len(first)]
    # Averaging two sightings halves the noise variance.
    assert np.std(xyz[:, 2]) == pytest.approx(1e-4 / math.sqrt(2), rel=0.1)
    assert merge_double_coverage(cloud.records(), 0.0)[1] == 0


@pytest.mark.slow
def test_table_top_is_seen_twice_in_a_full_turn_and_merged(tmp_path):
    """The thesis's observation (Sec. 5.2): with the axis in the middle of the image a full turn gives two
    points for one spot of the table top; --merge-mm keeps one, closer to the truth. (The default rig's
    camera sees little of the table behind the axis; this one looks down at 50 degrees.)"""
    assert (
        lprf_main(
            [
                "sim",
                "render",
                "table",
                "--out",
                str(tmp_path),
                "--angles",
                "0:360:45",
                "--scale",
                "0.25",
                "--laser",
                "pair",
                "--set",
                "camera_placement.depression_deg=50",
                "--set",
                "camera_placement.look_height=0.0",
            ]
        )
        == 0
    )
    Calibration.from_sim_truth(json.loads((tmp_path / "frame_0000.truth.json").read_text())).write(tmp_path / "c.yaml")
    spread = {}
    for merge in ("0", "1.0"):
        out = tmp_path / f"table_{merge}.ply"
        assert (
            lprf_main(
                [
                    "reconstruct",
                    str(tmp_path),
                    "--calibration",
                    str(tmp_path / "c.yaml"),
                    "--out",
                    str(out),
                    "--merge-mm",
                    merge,
                ]
            )
            == 0
        )
        cloud = read_ply(out)
        spread[merge] = (
            len(cloud["z"]),
            np.std(scenes.table_scene().surface_distance(np.column_stack([cloud["x"], cloud["y"], cloud["z"]]))),
        )
        meta = json.loads(out.with_suffix(".ply.json").read_text())
        assert meta["points"] == len(cloud["z"]) and meta["merge_mm"] == float(merge)
    assert meta["merged_points"] > 0.25 * spread["0"][0]
    assert spread["1.0"][0] == spread["0"][0] - meta["merged_points"]
    assert spread["1.0"][1] < spread["0"][1]


def test_the_journal_recovers_every_complete_cut_of_a_killed_scan(tmp_path):
    """What a killed node leaves: the cuts flushed so far and possibly half of the next. Every complete
    cut comes back with its angle and the scan's settings; the torn one is left out."""
    rng = np.random.default_rng(0)
    cuts = [np.zeros(n, CLOUD_DTYPE) for n in (5, 0, 7)]
    for cut in cuts:
        for name in CLOUD_DTYPE.names:
            cut[name] = rng.normal(size=len(cut))
    path = tmp_path / "scan.scan-journal"
    journal = ScanJournal(path, {"frame_id": "lprf_table", "started": "2026-12-14T03:00:00+00:00", "mode": "step"})
    for k, cut in enumerate(cuts):
        journal.append(cut, 0.5 * k)
    intact = path.read_bytes()
    path.write_bytes(intact + intact[-156:-70])  # a header and half its cut, as a kill mid-write leaves it
    cloud, settings = recover_journal(path)
    assert cloud.cuts == 3 and cloud.angles == [0.0, 0.5, 1.0] and settings["mode"] == "step"
    assert np.array_equal(cloud.records(), np.concatenate(cuts))
    assert cloud.started.isoformat() == "2026-12-14T03:00:00+00:00"
    journal.finish()
    assert not path.exists()
    (tmp_path / "bad.scan-journal").write_bytes(b"not json\n")
    with pytest.raises(ReconstructionError, match="not a scan journal"):
        recover_journal(tmp_path / "bad.scan-journal")
