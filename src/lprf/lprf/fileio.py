"""Files written so that a reader never sees a partial one: write beside, flush, fsync, rename; YAML files
read with one clear error for a missing, unreadable or malformed file; and values made plain for them."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lprf.errors import LprfError

if TYPE_CHECKING:
    import numpy as np


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path in the target's folder; on success it replaces `path` in one rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode())


def write_json(path: str | os.PathLike, obj: object) -> None:
    write_text(path, json.dumps(obj, indent=1) + "\n")


def plain(value: object) -> Any:
    """numpy arrays and scalars, tuples and dataclasses as the plain lists, numbers and dicts that YAML and
    JSON write (dict keys as strings)."""
    import dataclasses

    import numpy as np

    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return plain(dataclasses.asdict(value))
    return value


def read_yaml(path: str | os.PathLike, what: str = "file", error: type[Exception] = LprfError) -> Any:
    """The content of a YAML file; a missing, unreadable or malformed one raises `error`, saying which."""
    import yaml

    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise error(f"{what} {path} cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path} is not text (UTF-8): byte {exc.start} is 0x{exc.object[exc.start]:02x}") from None
    except yaml.YAMLError as exc:
        raise error(f"{path} is not valid YAML: {exc}") from None


def write_png(path: str | os.PathLike, image: np.ndarray, rgb: bool = True) -> None:
    """PNG of an image, stored in OpenCV's channel order (BGR), which read_image turns back into RGB.
    `rgb`: a colour image's channels are in RGB order (False: already BGR, e.g. a bgr8 ROS image)."""
    import cv2

    if image.ndim == 3 and rgb:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise LprfError(f"could not encode {path} as PNG")
    write_bytes(path, data.tobytes())


def read_image(path: str | os.PathLike) -> np.ndarray:
    """An 8-bit mono image, or RGB (OpenCV reads colour as BGR; the tracker's red channel is channel 0)."""
    import cv2
    import numpy as np

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise LprfError(f"{path} is not a readable image")
    if image.dtype != np.uint8:
        raise LprfError(f"{path}: {image.dtype} images are not supported; use 8-bit images")
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels == 1:
        return image.reshape(image.shape[:2])
    if channels in (3, 4):
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB if channels == 3 else cv2.COLOR_BGRA2RGB)
    raise LprfError(f"{path} has {channels} channels; use mono or colour (RGB) images")
