"""The scan procedure without DDS: a stand-in table that turns (states on the feed as it goes) and a stand-in
camera whose lines are a known object's points seen at the table's true angle. Every cut of a step or a
continuous scan must land on that object in the table frame (so each line got its own angle), and a scan
that stops early keeps what it had, says why, and leaves a journal that recovery turns into a file."""

import math
import time

import numpy as np
import pytest

from lprf.allowed_paths import check_within
from lprf.camera_model import CameraModel
from lprf.errors import LprfError
from lprf_reconstruction.core import Model, table_to_camera
from lprf_reconstruction.ply import read_ply, read_scan_metadata
from lprf_reconstruction.scan import JOURNAL_SUFFIX, Filters, ScanCloud, ScanJournal
from lprf_reconstruction.session import (
    Cut,
    LineFeed,
    ScanAborted,
    ScanRecord,
    ScanSession,
    ScanSettings,
    recover_interrupted_scans,
)

RATE_HZ = 100.0  # the stand-in camera's lines and table states while the table turns
SETTLED_OFF_RAD = 1e-3  # where a step's turn ends, off the commanded angle: the encoder's angle is the cut's


def tilted_model() -> Model:
    """A table axis tilted in the camera frame, 0.5 m away: a wrong angle moves a cut by millimetres."""
    direction = np.array([0.0, -np.cos(0.5), -np.sin(0.5)])
    x = np.cross(direction, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    rotation = np.stack([x, np.cross(direction, x), direction])
    camera = CameraModel(640, 480, [[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]], np.zeros(5))
    return Model(camera, np.array([1.0, 0.0, 0.0]), -0.02, np.array([0.0, 0.0, 0.5]), direction, rotation)


# A ring of points on the table (table frame, m): what every cut must be a subset of.
OBJECT = np.array(
    [
        [0.05 * math.cos(t), 0.05 * math.sin(t), h]
        for t in np.linspace(0, 2 * math.pi, 72, endpoint=False)
        for h in (0.01, 0.03)
    ]
)


class Rig:
    """The stand-ins: a table that turns at `speed` (instantly for a step), putting its states and the
    camera's lines (the object's points at the true angle, 4 per line) on the feed."""

    def __init__(
        self, feed: LineFeed, model: Model, lines_at_rest=True, before_turn=lambda turns: None, line_first=False
    ):
        self.feed, self.model, self.angle, self.sequence = feed, model, 0.0, 0
        self.lines_at_rest, self.turns, self.before_turn = lines_at_rest, [], before_turn
        self.line_first = line_first  # each line arrives before the table state of its stamp
        self.pending = None
        self.clock = 1000.0  # s, the lines' clock: a stamp is never in the past of the previous one

    def now(self) -> float:
        return self.clock

    def _tick(self, dt: float):
        self.clock += dt
        if not self.line_first:
            self.feed.add_state(self.clock, self.angle)
        self.sequence += 1
        pick = np.random.default_rng(self.sequence).choice(len(OBJECT), 4, replace=False)
        points = table_to_camera(self.model, OBJECT[pick], self.angle)
        self.feed.add_cut(Cut(self.clock, points, np.full(4, 100.0, np.float32), True), self.sequence)
        if self.line_first:  # the state of this line's stamp comes with the next tick (or the turn's end)
            if self.pending is not None:
                self.feed.add_state(*self.pending)
            self.pending = (self.clock, self.angle)

    def turn(self, angle, speed=0.0, on_feedback=None):
        self.before_turn(len(self.turns))  # a test's fault, injected before the n-th turn
        self.turns.append(angle)
        if speed:
            steps = max(int(abs(angle - self.angle) / speed * RATE_HZ), 1)
            start = self.angle
            for k in range(1, steps + 1):
                self.angle = start + (angle - start) * k / steps
                self._tick(1.0 / RATE_HZ)
                if on_feedback:
                    on_feedback(self.angle)
                time.sleep(1.0 / RATE_HZ)  # in real time: the scan's loop takes lines while the table turns
        else:
            self.angle = angle + SETTLED_OFF_RAD
            self.clock += 0.05
        self.feed.add_state(self.clock, self.angle)  # the table at rest: a state of its final angle, now
        self.pending = None
        if self.lines_at_rest:
            self._tick(0.01)
        return self.angle


class Progress:
    def __init__(self):
        self.angle, self.reports = 0.0, []

    def report(self, angle, publish=True):
        self.angle = angle
        self.reports.append(angle)


def session(tmp_path, rig, cancelled=lambda: False, timeout=2.0, warnings=None, merge_mm=0.0, output_path=""):
    record = ScanRecord(ScanCloud("lprf_table"), {"mode": "test", "merge_mm": merge_mm}, merge_mm, tmp_path)
    settings = ScanSettings(tmp_path, 0.0, timeout, True)
    return ScanSession(
        rig.model,
        Filters(None, None, None),
        record,
        settings,
        rig.feed,
        rig.turn,
        lambda: None,
        rig.now,
        cancelled,
        (warnings if warnings is not None else []).append,
        output_path,
    )


def on_object(records) -> float:
    """The largest distance (m) of a scan's points from the object's."""
    points = np.column_stack([records["x"], records["y"], records["z"]]).astype(float)
    return float(np.max(np.min(np.linalg.norm(points[:, None] - OBJECT[None], axis=2), axis=1)))


def test_a_step_scan_takes_one_line_per_angle_at_the_encoders_angle(tmp_path):
    model, feed = tilted_model(), LineFeed()
    rig = Rig(feed, model)
    scan = session(tmp_path, rig)
    angles = np.radians(np.arange(0, 360, 30))
    assert scan.run("step", angles, Progress()) == ""
    assert scan.record.cloud.cuts == 12 and np.allclose(scan.record.cloud.angles, angles + SETTLED_OFF_RAD)
    path, records, _ = scan.finish(str(tmp_path / "step.ply"))
    assert on_object(records) < 1e-6  # float32 records
    assert len(read_ply(path)["x"]) == 48 and not read_scan_metadata(path)["partial"]
    assert not list(tmp_path.glob(f"*{JOURNAL_SUFFIX}"))  # the journal goes once the PLY is safe


@pytest.mark.parametrize("line_first", [False, True])
def test_a_continuous_scan_gives_each_line_the_angle_at_its_stamp(tmp_path, line_first):
    model, feed = tilted_model(), LineFeed()
    rig = Rig(feed, model, lines_at_rest=False, line_first=line_first)
    warnings = []
    scan = session(tmp_path, rig, timeout=0.5, warnings=warnings)  # after the turn no line comes: the wait runs out
    progress = Progress()
    assert scan.run("continuous", (0.0, math.radians(90)), progress, speed=math.radians(90)) == ""
    # A second's turn: every line of the motion, none left out for want of a state (a line that came
    # before its state waits in the buffer until one brackets it).
    assert scan.record.cloud.cuts == rig.sequence >= 0.9 * RATE_HZ and not warnings, (rig.sequence, warnings)
    _, records, _ = scan.finish("")
    # A line given the angle of a state one tick away would lie ~0.8 mm off the ring.
    assert on_object(records) < 1e-5
    assert progress.reports and progress.reports[-1] == pytest.approx(math.radians(90))
    assert scan.record.settings["motion_window_s"][1] > scan.record.settings["motion_window_s"][0]


def test_a_cancelled_scan_keeps_its_cuts_and_says_why(tmp_path):
    model, feed = tilted_model(), LineFeed()
    rig = Rig(feed, model)
    scan = session(tmp_path, rig, cancelled=lambda: len(rig.turns) > 3)
    assert scan.run("step", np.radians(np.arange(0, 360, 30)), Progress()) == "cancelled"
    assert scan.record.partial and scan.record.cloud.cuts == 4  # cancelled after its fourth turn
    path, records, _ = scan.finish("")
    assert "_partial" in path.name and read_scan_metadata(path)["partial"] and on_object(records) < 1e-6


def test_no_line_ends_the_scan_with_the_angle_and_what_to_check(tmp_path):
    model, feed = tilted_model(), LineFeed()
    rig = Rig(feed, model, lines_at_rest=False)
    message = session(tmp_path, rig, timeout=0.2).run("step", np.radians([0.0, 10.0]), Progress())
    assert "no laser line at 0.00 deg within 0.2 s" in message and "laser_off_every" in message


def test_a_restarted_tracker_is_recorded_as_an_interruption(tmp_path):
    model, feed = tilted_model(), LineFeed()

    def restart_tracker(turns):
        if turns == 2:
            rig.sequence = 0  # its line count begins again

    rig = Rig(feed, model, before_turn=restart_tracker)
    scan = session(tmp_path, rig)
    assert scan.run("step", np.radians([0.0, 30.0, 60.0]), Progress()) == ""
    assert any("tracker restarted" in i for i in scan.record.interruptions)
    path, _, _ = scan.finish("")
    assert read_scan_metadata(path)["interruptions"] == scan.record.interruptions


def killed_scan(tmp_path, **options):
    """A step scan whose process dies after four turns: its journal is left, finish() never runs."""
    model, feed = tilted_model(), LineFeed()

    def die(turns):
        if turns == 4:
            raise ScanAborted("killed")

    rig = Rig(feed, model, before_turn=die)
    session(tmp_path, rig, **options).run("step", np.radians(np.arange(0, 360, 30)), Progress())


def test_a_killed_scans_journal_is_recovered_as_an_interrupted_scan(tmp_path):
    killed_scan(tmp_path, merge_mm=2.0)
    assert list(tmp_path.glob(f"*{JOURNAL_SUFFIX}"))
    (recovery,) = recover_interrupted_scans(tmp_path, 0.0)
    assert recovery.error is None
    record, path = recovery.record, recovery.path
    assert record.cloud.cuts == 4 and path.name.endswith("_interrupted.ply") and path.exists()
    assert record.merge_mm == 2.0  # the scan's own, not the node's current one
    assert read_scan_metadata(path)["partial"] and on_object(read_ply(path)) < 1e-6
    assert not list(tmp_path.glob(f"*{JOURNAL_SUFFIX}"))


def test_the_newest_journal_is_the_last_scan_even_when_it_cannot_be_saved(tmp_path):
    killed_scan(tmp_path)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    killed_scan(tmp_path, output_path=str(blocker / "scan.ply"))  # its folder cannot be made
    older, newer = recover_interrupted_scans(tmp_path, 0.0)
    assert older.error is None and older.path.exists()
    assert isinstance(newer.error, OSError) and newer.record is not None and newer.record.cloud.cuts == 4
    assert len(list(tmp_path.glob(f"*{JOURNAL_SUFFIX}"))) == 1  # kept for another try
    newer.record.write(str(tmp_path / "saved_elsewhere.ply"))  # what SaveScan does with another path
    assert not list(tmp_path.glob(f"*{JOURNAL_SUFFIX}"))  # saved: not recovered again at the next start


def test_a_journal_going_outside_the_allowed_roots_is_saved_beside_it_with_the_reason(tmp_path):
    outside = tmp_path.parent / f"{tmp_path.name}_outside" / "scan.ply"  # allowed when the scan began, not now
    killed_scan(tmp_path, output_path=str(outside))
    (recovery,) = recover_interrupted_scans(tmp_path, 0.0, lambda text: check_within(text, [tmp_path], "output_path"))
    assert recovery.error is None and recovery.path.parent == tmp_path and recovery.path.exists()
    assert "outside the folders" in recovery.refused and not outside.parent.exists()


def test_a_journal_whose_header_cannot_be_written_is_not_left_behind(tmp_path):
    with pytest.raises(TypeError):
        ScanJournal(tmp_path / f"scan{JOURNAL_SUFFIX}", {"settings": object()})
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "header",
    [b"[1, 2]", b'{"started": 3}', b'{"output_path": 5}', b'{"merge_mm": NaN}', b'{"started": "yesterday"}'],
)
def test_a_journal_with_a_broken_header_is_reported_not_raised(tmp_path, header):
    """Recovery runs as the node starts: one broken journal must not stop it, nor the others' recovery."""
    killed_scan(tmp_path)
    (tmp_path / f"scan_0{JOURNAL_SUFFIX}").write_bytes(header + b"\n")  # sorts first
    broken, recovered = recover_interrupted_scans(tmp_path, 0.0)
    assert broken.record is None and broken.path is None and isinstance(broken.error, LprfError)
    assert recovered.error is None and recovered.path.exists()
