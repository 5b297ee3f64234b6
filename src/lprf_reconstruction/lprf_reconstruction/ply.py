"""Binary little-endian PLY of point clouds with named float32 fields (x, y, z, intensity, angle ...),
written atomically, with a metadata JSON beside it."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from lprf.errors import LprfError
from lprf.fileio import atomic_path, write_json


def write_ply(path: str | Path, fields: dict, comments: Iterable[str] = ()) -> None:
    """fields: name -> 1-D array (all the same length), stored as float32 vertex properties."""
    names = list(fields)
    columns = [np.asarray(fields[n], np.float32).ravel() for n in names]
    count = len(columns[0]) if columns else 0
    if any(len(c) != count for c in columns):
        raise LprfError("PLY fields of different lengths")
    header = [
        "ply",
        "format binary_little_endian 1.0",
        *[f"comment {c}" for c in comments],
        f"element vertex {count}",
        *[f"property float {n}" for n in names],
        "end_header",
    ]
    table = np.empty(count, dtype=[(n, "<f4") for n in names])
    for n, c in zip(names, columns):
        table[n] = c
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as out:
            out.write(("\n".join(header) + "\n").encode("ascii"))
            out.write(table.tobytes())


def read_ply(path: str | Path) -> dict:
    """The vertex fields of a binary little-endian float PLY (what write_ply writes)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LprfError(f"{path} cannot be read: {exc.strerror}") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise LprfError(f"{path} is not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise LprfError(f"{path}: only binary little-endian PLY is read")
    count, names = 0, []
    for line in header:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            if len(parts) != 3 or not parts[2].isdigit():
                raise LprfError(f"{path}: '{line}' gives no vertex count (element vertex N)")
            count = int(parts[2])
        elif parts[:1] == ["property"]:
            if len(parts) != 3 or parts[1] != "float":
                raise LprfError(f"{path}: property '{line}' is not one float (property float NAME)")
            if parts[2] in names:
                raise LprfError(f"{path}: property {parts[2]} is given twice")
            names.append(parts[2])
    if not names:
        raise LprfError(f"{path}: its vertices have no properties (property float x, ...)")
    body = data[end + len(b"end_header\n") :]
    dtype = np.dtype([(n, "<f4") for n in names])
    if len(body) < count * dtype.itemsize:
        raise LprfError(f"{path} is truncated: {len(body) // max(dtype.itemsize, 1)} of {count} points")
    table = np.frombuffer(body[: count * dtype.itemsize], dtype=dtype)
    return {n: table[n].astype(np.float64) for n in names}


def write_scan(path: str | Path, records: np.ndarray, metadata: dict) -> Path:
    """The scan PLY (one float property per field of the packed records) and `<path>.json` with the
    metadata (calibration, angles, counts, date)."""
    path = Path(path)
    write_ply(
        path,
        {name: records[name] for name in records.dtype.names},
        comments=[f"lprf scan, frame {metadata.get('frame_id', '')}"],
    )
    write_json(path.with_suffix(path.suffix + ".json"), metadata)
    return path


def read_scan_metadata(path: str | Path) -> dict:
    """The metadata write_scan stored beside a scan ({} when there is none or it is not readable JSON)."""
    side = Path(path).with_suffix(Path(path).suffix + ".json")
    try:
        data = json.loads(side.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}
