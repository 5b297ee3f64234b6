"""A scan, the procedure without ROS: the step and continuous loops, which line belongs to which table angle,
the journal that keeps the cuts on disk as they come, and the recovery of a scan whose process was killed.
The table and the laser sit behind two callables (the node's action and service clients; a test's stand-ins),
the lines and table states arrive through a LineFeed from any thread, and time is the caller's clock (the
lines' stamps are ROS time, which may be simulated)."""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from lprf import geometry as geo
from lprf.errors import LprfError

from .core import Model, ReconstructionError, cloud_array, to_table
from .ply import write_scan
from .scan import (
    JOURNAL_SUFFIX,
    Filters,
    ScanCloud,
    ScanJournal,
    merge_double_coverage,
    recover_journal,
)


class ProgressSink(Protocol):
    """Hears a scan's progress: the node's feedback publisher, a test's recorder."""

    angle: float  # the last angle reported

    def report(self, angle: float, publish: bool = True) -> None: ...


STATE_HISTORY_S = 120.0
FEEDBACK_PERIOD_S = 0.2
INTERRUPTED = "the reconstruction node stopped during the scan (killed?); the cuts it had received are kept"


class ScanAborted(Exception):
    """The scan stopped early (cancel, a table fault, no lines): what was captured is kept."""


class Cut(NamedTuple):
    """A tracked line, triangulated in the camera frame."""

    stamp: float  # s, the image's
    camera_points: np.ndarray  # (n, 3) m
    intensity: np.ndarray  # (n,) the line's peak values
    laser_off_subtracted: bool


class LineFeed:
    """The table states and the triangulated lines as they arrive (any thread), with the waits a scan needs.
    While a scan records, every line is also buffered for the continuous loop, and a tracker whose line
    count begins again (restarted) is noted as an interruption."""

    def __init__(self) -> None:
        self.lock = threading.Condition()
        self.state_stamps: list = []
        self.state_angles: list = []
        self.last_cut: Cut | None = None
        self.buffer: list | None = None  # the lines of a continuous scan not yet taken
        self.recording = False
        self.restarts: list = []
        self._sequence: int | None = None

    def add_state(self, stamp: float, angle: float) -> None:
        with self.lock:
            self.state_stamps.append(stamp)
            self.state_angles.append(angle)
            if self.state_stamps[-1] - self.state_stamps[0] > STATE_HISTORY_S:
                del self.state_stamps[: len(self.state_stamps) // 4], self.state_angles[: len(self.state_angles) // 4]
            self.lock.notify_all()

    def add_cut(self, cut: Cut, sequence: int) -> None:
        with self.lock:
            if self.recording and self._sequence is not None and sequence <= self._sequence:
                self.restarts.append(f"the tracker restarted (its line count began again) at {cut.stamp:.3f} s")
            self._sequence = sequence
            self.last_cut = cut
            if self.buffer is not None:
                self.buffer.append(cut)
            self.lock.notify_all()

    def start_recording(self, restarts: list) -> None:
        """From now on a restarted tracker is noted in `restarts` (a scan record's, so that a save during
        the scan has them too)."""
        with self.lock:
            self.recording, self._sequence, self.restarts = True, None, restarts

    def stop_recording(self) -> None:
        with self.lock:
            self.recording, self.buffer = False, None

    def state_angle(self, stamp: float) -> float | None:
        """The table angle at `stamp` interpolated from the states around it (a few: the history is long
        and this runs for every line), or None."""
        with self.lock:
            k = bisect.bisect_left(self.state_stamps, stamp)
            lo, hi = max(k - 2, 0), k + 2
            return geo.angle_at(self.state_stamps[lo:hi], self.state_angles[lo:hi], stamp)

    def line_angle(self, stamp: float, attached: float | None) -> float | None:
        """A line's table angle: interpolated from the table states around the image's stamp (right for a
        turning table); when no state after the stamp has arrived yet (topics are not ordered against each
        other), the angle the tracker attached (`attached`, None if none), which is as fresh; else None."""
        with self.lock:
            bracketed = bool(self.state_stamps) and self.state_stamps[-1] >= stamp
        if bracketed or attached is None:
            return self.state_angle(stamp)
        return attached

    def wait_for_cut(self, after: float, laser_off: bool, deadline: float, cancelled: Callable[[], bool]) -> Cut:
        """The first line stamped at or after `after` (and, with `laser_off`, tracked on a laser-off-subtracted
        image); ScanAborted on a cancel, TimeoutError past `deadline` (time.monotonic())."""
        with self.lock:
            while (
                self.last_cut is None
                or self.last_cut.stamp < after
                or (laser_off and not self.last_cut.laser_off_subtracted)
            ):
                if cancelled():
                    raise ScanAborted("cancelled")
                if time.monotonic() > deadline:
                    raise TimeoutError
                self.lock.wait(0.05)
            return self.last_cut


@dataclass
class ScanSettings:
    output_dir: Path  # where the journal is kept
    settle_s: float = 0.0  # a step's line is taken from an image exposed this long after the table stopped
    line_timeout_s: float = 5.0
    laser_off: bool = False  # step scans take only lines tracked on a laser-off-subtracted image


@dataclass
class ScanRecord:
    """A scan's cloud and what describes it: what SaveScan writes again, and what a recovered journal gives."""

    cloud: ScanCloud
    settings: dict  # the metadata's settings (mode, angles, filters, calibration...)
    merge_mm: float
    output_dir: Path
    partial: bool = False
    interruptions: list = field(default_factory=list)
    turning: bool = False  # the table is still turning for it: saved now, it is partial
    journal: Path | None = None  # a recovered scan's journal, removed once the scan is saved

    def default_path(self) -> Path:
        stamp = self.cloud.started.strftime("%Y%m%dT%H%M%S")
        return self.output_dir / f"scan_{stamp}{'_partial' if self.partial else ''}.ply"

    def write(self, path_text: str = "", partial: bool | None = None) -> tuple:
        """The scan (double coverage merged) as PLY + metadata at path_text (empty: the default path);
        returns (path, records, merged count)."""
        partial = self.partial if partial is None else partial
        records, merged = merge_double_coverage(self.cloud.records(), self.merge_mm / 1000.0)
        path = Path(path_text) if path_text else self.default_path()
        write_scan(
            path,
            records,
            self.cloud.metadata(
                points=len(records),
                partial=partial,
                merged_points=merged,
                **self.settings,
                **({"interruptions": self.interruptions} if self.interruptions else {}),
            ),
        )
        if self.journal is not None:
            self.journal.unlink(missing_ok=True)
            self.journal = None
        return path, records, merged


class ScanSession:
    """One scan: turns the table with `turn(angle, speed, on_feedback) -> final angle` (ScanAborted on a
    fault), switches the laser on with `switch_laser_on()`, takes the lines from `feed`, and writes every
    cut to the journal as it is added. `progress.report(angle, publish=True)` receives the progress;
    `cancelled()` says when to stop; `now()` is the lines' clock (s); `warn(text)` hears of lines left out."""

    def __init__(
        self,
        model: Model,
        filters: Filters,
        record: ScanRecord,
        settings: ScanSettings,
        feed: LineFeed,
        turn: Callable,
        switch_laser_on: Callable[[], None],
        now: Callable[[], float],
        cancelled: Callable[[], bool],
        warn: Callable[[str], None],
        output_path: str = "",
    ) -> None:
        self.model, self.filters, self.record, self.settings, self.feed = model, filters, record, settings, feed
        self.turn, self.switch_laser_on, self.now, self.cancelled = turn, switch_laser_on, now, cancelled
        self.warn = warn
        cloud = record.cloud
        self.journal = ScanJournal(
            settings.output_dir / f"scan_{cloud.started:%Y%m%dT%H%M%S%f}{JOURNAL_SUFFIX}",
            {
                "frame_id": cloud.frame_id,
                "started": cloud.started.isoformat(),
                "output_path": output_path,
                **record.settings,
            },
        )

    def run(self, mode: str, angles_or_range: np.ndarray | tuple, progress: ProgressSink, speed: float = 0.0) -> str:
        """Runs a step scan over `angles_or_range` (its angles, rad) or a continuous one (start, end, at
        `speed` rad/s); returns '' when it completed, else why it stopped (the record is then partial)."""
        self.feed.start_recording(self.record.interruptions)
        message = ""
        try:
            self.switch_laser_on()
            if mode == "step":
                self._step_scan(angles_or_range, progress)
            else:
                self._continuous_scan(*angles_or_range, speed, progress)
        except ScanAborted as exc:
            message, self.record.partial = str(exc), True
        finally:
            self.feed.stop_recording()
        return message

    def finish(self, output_path: str) -> tuple:
        """Writes the scan; the journal goes once the PLY is safe. Returns (path, records, merged)."""
        written = self.record.write(output_path)
        self.journal.finish()
        return written

    def _add_cut(self, camera_points: np.ndarray, intensity: np.ndarray, angle: float) -> None:
        points = to_table(self.model, camera_points, angle)
        ok = self.filters.keep(points)
        records = cloud_array(points[ok], intensity[ok], angle)
        self.record.cloud.add(records, angle)
        self.journal.append(records, angle)

    def _step_scan(self, angles, progress) -> None:
        timeout, settle, laser_off = self.settings.line_timeout_s, self.settings.settle_s, self.settings.laser_off
        for angle in angles:
            if self.cancelled():  # the turn may notice too; a table that is already there would not
                raise ScanAborted("cancelled")
            final = self.turn(angle)
            rest = self.now() + settle
            try:
                cut = self.feed.wait_for_cut(rest, laser_off, time.monotonic() + timeout + settle, self.cancelled)
            except TimeoutError:
                raise ScanAborted(
                    f"no laser line at {math.degrees(angle):.2f} deg within {timeout:g} s "
                    "(are the camera and tracker running, and the laser on?"
                    + (" scan.laser_off needs the camera's laser_off_every)" if laser_off else ")")
                ) from None
            self._add_cut(cut.camera_points, cut.intensity, final)
            progress.report(final)

    def _continuous_scan(self, start: float, end: float, speed: float, progress) -> None:
        self.turn(start)
        with self.feed.lock:
            self.feed.buffer = []
        started = self.now()
        done = threading.Event()
        motion = {}

        def run():
            try:
                motion["final"] = self.turn(end, speed, lambda angle: progress.report(angle, publish=False))
            except ScanAborted as exc:
                motion["error"] = exc
            done.set()

        threading.Thread(target=run, daemon=True).start()
        while not done.wait(FEEDBACK_PERIOD_S):
            self._take_continuous_lines(started)
            progress.report(progress.angle)
        ended = self.now()
        self.record.settings["motion_window_s"] = [started, ended]  # every line stamped in it is a cut
        self._take_continuous_lines(started, ended, wait_states=True)
        progress.report(progress.angle)
        if "error" in motion:
            raise motion["error"]
        if self.record.cloud.cuts == 0:
            raise ScanAborted("no laser line arrived while the table turned (are the camera and tracker running?)")

    def _take_continuous_lines(self, started: float, ended: float | None = None, wait_states: bool = False) -> None:
        """Adds the buffered lines whose angle the table states now bracket (every line of the motion)."""
        feed = self.feed
        if wait_states:  # lines exposed before the end, and the states after them, may still be on their way
            with feed.lock:
                feed.lock.wait_for(lambda: feed.last_cut and feed.last_cut.stamp > ended, self.settings.line_timeout_s)
                feed.lock.wait_for(lambda: feed.state_stamps and feed.state_stamps[-1] >= ended, 1.0)
        with feed.lock:
            lines, feed.buffer = feed.buffer or [], []
            newest = feed.state_stamps[-1] if feed.state_stamps else -math.inf
        keep = []
        for line in lines:
            if line.stamp < started or (ended is not None and line.stamp > ended):
                continue
            if line.stamp > newest and ended is None:
                keep.append(line)  # its angle is not bracketed yet
                continue
            angle = feed.state_angle(line.stamp)
            if angle is None:
                self.warn(f"a line at {line.stamp:.3f} s has no table state near it; left out")
                continue
            self._add_cut(line.camera_points, line.intensity, angle)
        with feed.lock:
            if feed.buffer is not None:
                feed.buffer[:0] = keep


@dataclass
class Recovery:
    """One interrupted scan's journal and what became of it: its record (None when the journal could not be
    read), the path it was saved to, or why it was not saved; `refused`: why it was not saved where the scan
    was going (its output_path refused by the node's allowed roots now), when it was saved beside its journal."""

    journal: Path
    record: ScanRecord | None = None
    path: Path | None = None
    error: Exception | None = None
    refused: str = ""


def recover_interrupted_scans(
    output_dir: Path, merge_mm: float, check_path: Callable[[str], Path] = Path
) -> list[Recovery]:
    """Scans whose process was killed left their journal: their complete cuts are saved as an interrupted,
    partial scan beside where they were going (as `check_path` takes it: a node's allowed roots; beside the
    journal when it refuses), merged at the scan's own merge_mm (`merge_mm` for a journal that has none).
    Returns one Recovery per journal, oldest first: the last record read is the node's last scan, which
    SaveScan can then save elsewhere."""
    recoveries = []
    for journal in sorted(Path(output_dir).glob(f"*{JOURNAL_SUFFIX}")):
        recovery = Recovery(journal)
        try:
            cloud, settings = recover_journal(journal)
            output_path = settings.pop("output_path", "")
            if not isinstance(output_path, str):
                raise ReconstructionError(f"its output_path is {output_path!r}, not a path")
            target = journal.with_suffix(".ply")
            try:
                target = check_path(output_path) if output_path else target
            except LprfError as exc:
                recovery.refused = str(exc)
            settings.pop("frame_id", None)
            settings.pop("started", None)
            scan_merge_mm = settings.get("merge_mm", merge_mm)
            if isinstance(scan_merge_mm, bool) or not isinstance(scan_merge_mm, (int, float)):
                raise ReconstructionError(f"its merge_mm is {scan_merge_mm!r}, not a distance")
            if not (math.isfinite(scan_merge_mm) and scan_merge_mm >= 0):
                raise ReconstructionError(f"its merge_mm is {scan_merge_mm!r}, not a distance >= 0")
            recovery.record = ScanRecord(
                cloud, settings, float(scan_merge_mm), Path(output_dir), True, [INTERRUPTED], journal=journal
            )
            recovery.path = target.with_name(f"{target.stem}_interrupted.ply")
            recovery.record.write(str(recovery.path))
        except (LprfError, OSError, ValueError) as exc:
            recovery.error = exc
        recoveries.append(recovery)
    return recoveries
