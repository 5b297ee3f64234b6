"""The image-folder manifest (`manifest.yaml`) shared by the folder camera backend, the simulator's
output and the offline calibration and reconstruction commands:

    board: {cols: 8, rows: 7, square_mm: 35}      # squares, not inner corners (optional)
    frames:
      - image: frame_0000.png
        laser_off: frame_0000_off.png            # optional: the same view with the laser off
        table_angle_deg: 30.0                    # optional
        stamp: 0.0                               # optional, seconds
        laser: true                              # optional: whether the laser was on in `image`
        truth: frame_0000.truth.json             # optional: simulator ground truth
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lprf.errors import LprfError
from lprf.fileio import read_yaml, write_text

MANIFEST_NAME = "manifest.yaml"


class ManifestError(LprfError):
    pass


@dataclass
class ManifestFrame:
    image: str
    laser_off: str | None = None
    table_angle_deg: float | None = None
    stamp: float | None = None
    laser: bool = True
    truth: str | None = None


@dataclass
class Manifest:
    frames: list = field(default_factory=list)
    board: dict | None = None

    def to_yaml(self) -> str:
        data = {}
        if self.board:
            data["board"] = dict(self.board)
        data["frames"] = [{k: v for k, v in vars(f).items() if v is not None} for f in self.frames]
        return yaml.safe_dump(data, sort_keys=False)

    def write(self, folder: str | Path) -> Path:
        path = Path(folder) / MANIFEST_NAME
        write_text(path, self.to_yaml())
        return path


def leads_out(name: str) -> bool:
    """Whether a manifest's file name leaves its folder: absolute, or climbing by `..`."""
    return Path(name).is_absolute() or ".." in Path(name).parts


def read_manifest(folder: str | Path) -> Manifest:
    """Reads and checks `folder/manifest.yaml`: every named file must exist, in the folder."""
    folder = Path(folder)
    path = folder / MANIFEST_NAME
    try:
        is_folder, has_manifest = folder.is_dir(), path.is_file()
    except OSError as exc:  # e.g. a name too long for the file system (is_dir raises on that)
        raise ManifestError(f"{folder} cannot be read ({exc.strerror}); give a folder holding images") from None
    if not is_folder:
        raise ManifestError(f"{folder} is not a folder; give a folder holding images and {MANIFEST_NAME}")
    if not has_manifest:
        raise ManifestError(
            f"{path} is missing; a data folder needs a {MANIFEST_NAME} listing its frames "
            "(see `lprf sim render --help` for one that writes it)"
        )
    data = read_yaml(path, "manifest", ManifestError)
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list) or not data["frames"]:
        raise ManifestError(f"{path} needs a non-empty `frames:` list")
    frames, missing = [], []
    known = set(ManifestFrame.__dataclass_fields__)
    for i, entry in enumerate(data["frames"]):
        if not isinstance(entry, dict) or "image" not in entry:
            raise ManifestError(f"{path}: frame {i} needs at least `image: FILE`")
        unknown = set(entry) - known
        if unknown:
            raise ManifestError(f"{path}: frame {i} has unknown keys {sorted(unknown)}; known: {sorted(known)}")
        try:
            frame = ManifestFrame(**entry)
            frame.table_angle_deg = None if frame.table_angle_deg is None else float(frame.table_angle_deg)
            frame.stamp = None if frame.stamp is None else float(frame.stamp)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ManifestError(f"{path}: frame {i}: {exc}") from None
        names = {"image": frame.image, "laser_off": frame.laser_off, "truth": frame.truth}
        wrong = [key for key, name in names.items() if name is not None and not (isinstance(name, str) and name)]
        if wrong:
            raise ManifestError(f"{path}: frame {i}: {', '.join(wrong)} must name a file (a non-empty text)")
        outside = [name for name in names.values() if name is not None and leads_out(name)]
        if outside:
            # The folder is what a node's allowed roots checked (lprf.allowed_paths): its files stay in it.
            raise ManifestError(
                f"{path}: frame {i} names {', '.join(outside)}, outside the folder; a manifest names files in "
                "its own folder (relative names without '..'): copy or link the files into it"
            )
        for name in names.values():
            try:
                if name is not None and not (folder / name).is_file():
                    missing.append(name)
            except OSError as exc:  # e.g. a name too long for the file system (is_file passes that on)
                raise ManifestError(f"{path}: frame {i}: {name[:80]!r} cannot be read ({exc.strerror})") from None
        frames.append(frame)
    if missing:
        shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise ManifestError(f"{path} names {len(missing)} missing file(s): {shown}; fix the names or add the files")
    board = data.get("board")
    if board is not None:
        if not isinstance(board, dict) or not {"cols", "rows", "square_mm"} <= set(board):
            raise ManifestError(f"{path}: `board:` needs cols, rows (squares) and square_mm")
    return Manifest(frames, board)
