"""Full scans (pure core, no ROS): the plan of a scan's table angles, the filters of the scanning volume
and the table top, the accumulated cloud of many cuts, and the merge of the double coverage the thesis
noted (a laser plane through the axis sees the same surface again half a turn later, from the other side);
the journal that lets a scan survive its node being killed."""

from __future__ import annotations

import datetime
import json
import math
import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lprf import names

from .core import CLOUD_DTYPE, ReconstructionError, in_scan_volume, off_table_top

MAX_STEPS = 100_000


def step_angles(start: float, end: float, step: float) -> np.ndarray:
    """The table angles (rad) of a step scan: start, start ± step, ... up to end (included when the steps
    land on it; the last step is shortened otherwise, so the whole range is covered). An end a whole number
    of turns from the start is the start's pose again and is left out."""
    if not all(math.isfinite(x) for x in (start, end, step)):
        raise ReconstructionError("start_angle, end_angle and step must be finite numbers of radians")
    if step <= 0:
        raise ReconstructionError(f"step {step:g} rad: give a positive step (e.g. 0.0175 rad = 1 deg)")
    span = end - start
    if abs(span) < 1e-9:
        raise ReconstructionError("start_angle equals end_angle: there is nothing to scan")
    count = math.ceil(abs(span) / step - 1e-9)
    if count > MAX_STEPS:
        raise ReconstructionError(
            f"{count} steps of {math.degrees(step):g} deg: at most {MAX_STEPS}; take a larger step"
        )
    angles = start + math.copysign(step, span) * np.arange(count + 1)
    angles[-1] = end
    turns = abs(span) / (2 * math.pi)
    if abs(turns - round(turns)) < 1e-9 and len(angles) > 1:
        angles = angles[:-1]
    return angles


def check_continuous(start: float, end: float, speed: float) -> None:
    if not all(math.isfinite(x) for x in (start, end, speed)):
        raise ReconstructionError("start_angle, end_angle and speed must be finite numbers")
    if speed <= 0:
        raise ReconstructionError(f"speed {speed:g} rad/s: a continuous scan needs a positive speed")
    if abs(end - start) < 1e-9:
        raise ReconstructionError("start_angle equals end_angle: there is nothing to scan")


@dataclass
class Filters:
    """Table-frame filters, in metres; None: off."""

    volume_radius: float | None = None
    volume_height: float | None = None
    table_tolerance: float | None = None

    def __post_init__(self):
        if (self.volume_radius is None) != (self.volume_height is None):
            raise ReconstructionError("the scan volume needs both a radius and a height")
        for name in ("volume_radius", "volume_height"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ReconstructionError(f"scan volume {name.split('_')[1]} {value:g}: give a positive size")
        if self.table_tolerance is not None and not self.table_tolerance >= 0:
            raise ReconstructionError(f"table-top tolerance {self.table_tolerance:g}: give a distance >= 0")

    @property
    def active(self) -> bool:
        return self.volume_radius is not None or self.table_tolerance is not None

    def keep(self, points: np.ndarray) -> np.ndarray:
        """Mask of the finite points that pass the filters."""
        ok = np.all(np.isfinite(points), axis=1)
        if self.volume_radius is not None:
            ok &= in_scan_volume(points, self.volume_radius, self.volume_height)
        if self.table_tolerance is not None:
            ok &= off_table_top(points, self.table_tolerance)
        return ok

    def describe(self) -> dict:
        mm = lambda x: None if x is None else x * 1000.0  # noqa: E731
        return {
            "scan_volume_mm": None if self.volume_radius is None else [mm(self.volume_radius), mm(self.volume_height)],
            "table_removed_mm": mm(self.table_tolerance),
        }


class ScanCloud:
    """The cuts of one scan, accumulated as packed float32 records (20 bytes a point, so a 2-million-point
    scan holds 40 MB)."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        self._lock = threading.Lock()  # a node saves a partial scan while cuts are still added
        self._chunks: list[np.ndarray] = []
        self.angles: list[float] = []
        self.points = 0
        self.started = datetime.datetime.now(datetime.timezone.utc)

    @property
    def cuts(self) -> int:
        return len(self.angles)

    def add(self, records: np.ndarray, angle: float) -> None:
        with self._lock:
            self._chunks.append(records)
            self.angles.append(float(angle))
            self.points += len(records)

    def records(self) -> np.ndarray:
        with self._lock:
            if len(self._chunks) > 1:
                self._chunks = [np.concatenate(self._chunks)]
            return self._chunks[0] if self._chunks else np.zeros(0, CLOUD_DTYPE)

    def metadata(self, **extra: object) -> dict:
        """The scan's description for its JSON; `extra` adds to it or overrides (e.g. points after a merge)."""
        return {
            "frame_id": self.frame_id,
            "cuts": self.cuts,
            "points": self.points,
            "angles_deg": [round(math.degrees(a), 6) for a in self.angles],
            "started": self.started.isoformat(timespec="seconds"),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            **extra,
        }


JOURNAL_SUFFIX = ".scan-journal"
_CUT_HEADER = struct.Struct("<4sId")  # tag, point count, table angle (rad)
_CUT_TAG = b"CUT1"


class ScanJournal:
    """A running scan's cuts appended to a file as they arrive, so that a scan outlives its node being
    killed: the next start recovers every complete cut (`recover_journal`). One JSON line of the scan's
    settings, then per cut a header and its packed records; flushed per cut (a killed process loses
    nothing the kernel already has)."""

    def __init__(self, path: str | Path, settings: dict) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        try:
            self._file.write(json.dumps(settings).encode() + b"\n")
            self._file.flush()
        except BaseException:  # a journal without its header could not be recovered: none is left behind
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise

    def append(self, records: np.ndarray, angle: float) -> None:
        self._file.write(_CUT_HEADER.pack(_CUT_TAG, len(records), float(angle)))
        self._file.write(np.ascontiguousarray(records, CLOUD_DTYPE).tobytes())
        self._file.flush()

    def finish(self) -> None:
        """The scan is saved: the journal goes."""
        self._file.close()
        self.path.unlink(missing_ok=True)


def recover_journal(path: str | Path) -> tuple[ScanCloud, dict]:
    """(ScanCloud of the journal's complete cuts, the scan's settings); a cut torn by the kill is left out."""
    data = Path(path).read_bytes()
    line, _, body = data.partition(b"\n")
    try:
        settings = json.loads(line)
    except ValueError:
        raise ReconstructionError(f"{path} is not a scan journal") from None
    frame_id, started = (settings.get(k, "") if isinstance(settings, dict) else None for k in ("frame_id", "started"))
    if not (isinstance(frame_id, str) and isinstance(started, str)):
        raise ReconstructionError(f"{path}: its first line is not a scan's settings (frame_id, started)")
    cloud = ScanCloud(frame_id or names.TABLE_FRAME)
    if started:
        try:
            cloud.started = datetime.datetime.fromisoformat(started)
        except ValueError:
            raise ReconstructionError(f"{path}: its start time {started!r} is not a date") from None
    offset = 0
    while offset + _CUT_HEADER.size <= len(body):
        tag, count, angle = _CUT_HEADER.unpack_from(body, offset)
        end = offset + _CUT_HEADER.size + count * CLOUD_DTYPE.itemsize
        if tag != _CUT_TAG or end > len(body):
            break
        cloud.add(np.frombuffer(body, CLOUD_DTYPE, count, offset + _CUT_HEADER.size).copy(), angle)
        offset = end
    return cloud, settings


def merge_double_coverage(records: np.ndarray, distance: float) -> tuple[np.ndarray, int]:
    """Merges the surface seen twice: each point of a cut taken half a turn or more from the first cut's
    side (table angle mod 360 deg in the second half-turn from the first cut) that lies within `distance`
    (m) of a point seen from the first half-turn is averaged into that point instead of being kept twice.
    Returns the merged records and how many points were merged away."""
    from scipy.spatial import cKDTree

    if len(records) == 0 or distance <= 0:
        return records, 0
    turn = np.mod(records["angle"].astype(float) - float(records["angle"][0]), 2 * np.pi)
    first = turn < np.pi - 1e-4  # a cut half a turn from the first (to float32 rounding) is its other side
    a, b = records[first], records[~first]
    if len(a) == 0 or len(b) == 0:
        return records, 0
    xyz = lambda r: np.column_stack([r["x"], r["y"], r["z"]]).astype(float)  # noqa: E731
    nearest_distance, nearest = cKDTree(xyz(a)).query(xyz(b), distance_upper_bound=distance)
    matched = np.isfinite(nearest_distance)
    sums = np.zeros((len(a), 4))
    counts = np.ones(len(a))
    np.add.at(sums, nearest[matched], np.column_stack([xyz(b[matched]), b["intensity"][matched]]))
    np.add.at(counts, nearest[matched], 1.0)
    merged = a.copy()
    for k, name in enumerate(("x", "y", "z", "intensity")):
        merged[name] = (a[name] + sums[:, k]) / counts
    return np.concatenate([merged, b[~matched]]), int(matched.sum())
