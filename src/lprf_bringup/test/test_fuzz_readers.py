"""Every reader of a user's file, fuzzed: the manifest, the calibration file, PLY, bags, profiles and their
parameter files. Each is given a valid file mutated at random, as bytes (truncated, bytes replaced or
inserted) or, for YAML, as its structure (any value in any place: wrong types, NaN and infinities, huge
numbers, unicode, keys dropped). It must read the file or refuse it with an LprfError saying what is wrong;
no other exception, and nothing written beside it.

The test runs a fixed budget of cases (FUZZ_EXAMPLES, from the environment, 40 by default); the benchmark
`bench/bench_fuzz.py` runs the same properties with more and states how many were tried."""

import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from lprf.errors import LprfError

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "40"))
fuzz = settings(  # noqa: E501
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
pytestmark = pytest.mark.slow

yaml_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(10**30, 10**40)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
    | st.sampled_from(["", "ä→𝄞", "../../etc", "-1", "nan", "${run_dir}", "${nope}"]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


@st.composite
def byte_mutations(draw, seed: bytes) -> bytes:
    """`seed` truncated, with bytes replaced, or with bytes inserted."""
    data = bytearray(seed)
    kind = draw(st.sampled_from(["truncate", "replace", "insert"]))
    if kind == "truncate":
        return bytes(data[: draw(st.integers(0, max(len(data) - 1, 0)))])
    for _ in range(draw(st.integers(1, 8))):
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        byte = draw(st.integers(0, 255))
        if kind == "replace" and data:
            data[at] = byte
        else:
            data.insert(at, byte)
    return bytes(data)


@st.composite
def yaml_mutations(draw, seed: dict) -> str:
    """`seed` with one value anywhere in it replaced by any YAML value, or one key dropped."""
    data = yaml.safe_load(yaml.safe_dump(seed))
    places = list(_places(data))
    container, key = draw(st.sampled_from(places))
    if draw(st.booleans()) and isinstance(container, dict):
        del container[key]
    else:
        container[key] = draw(yaml_values)
    return yaml.safe_dump(data, allow_unicode=True)


def _places(data):
    """(container, key) of every value in a YAML tree."""
    items = data.items() if isinstance(data, dict) else enumerate(data)
    for key, value in list(items):
        yield data, key
        if isinstance(value, (dict, list)) and value:
            yield from _places(value)


def read_or_refuse(read, folder: Path):
    """`read()` returns, or raises an LprfError with a message; no file appears or changes in `folder`."""
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    try:
        read()
    except LprfError as exc:
        assert str(exc).strip(), "an error without a reason"
    after = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    assert after == before, "the reader wrote"


def test_every_seed_is_read(tmp_path):
    """The unmutated files are read: a fuzzer whose seed is refused would try the refusal alone."""
    from lprf.bag import BagReader
    from lprf.manifest import MANIFEST_NAME, read_manifest
    from lprf_bringup.bringup import load_profile
    from lprf_calibration.calibration_file import read_calibration
    from lprf_reconstruction.ply import read_ply, write_ply

    folder = manifest_folder(tmp_path / "manifest")
    (folder / MANIFEST_NAME).write_text(yaml.safe_dump(MANIFEST))
    assert len(read_manifest(folder).frames) == 2
    calibration_seed(tmp_path / "calib.yaml")
    assert read_calibration(tmp_path / "calib.yaml", need=("laser_plane", "table_axis")).laser_plane[1] == 0.25
    write_ply(tmp_path / "scan.ply", {"x": np.arange(5.0)})
    assert len(read_ply(tmp_path / "scan.ply")["x"]) == 5
    bag = BagReader(bag_seed(tmp_path))
    assert len(list(bag.messages(["/text"]))) == 20
    (tmp_path / "profile").mkdir()
    profile, _ = profile_seed(tmp_path / "profile")
    assert len(load_profile(str(profile), tmp_path / "run", tmp_path / "out", "rig_a").processes) == 7


# ---- the manifest -------------------------------------------------------------------------------------
MANIFEST = {
    "board": {"cols": 8, "rows": 7, "square_mm": 35.0},
    "frames": [
        {"image": "a.png", "laser_off": "b.png", "table_angle_deg": 30.0, "stamp": 1.5, "laser": True},
        {"image": "b.png", "truth": "t.json"},
    ],
}


def manifest_folder(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for name in ("a.png", "b.png", "t.json"):
        (path / name).write_bytes(b"x")
    return path


@fuzz
@given(data=st.data())
def test_the_manifest_reader(tmp_path_factory, data):
    from lprf.manifest import MANIFEST_NAME, read_manifest

    folder = manifest_folder(tmp_path_factory.mktemp("manifest"))
    seed = yaml.safe_dump(MANIFEST).encode()
    text = data.draw(yaml_mutations(MANIFEST).map(str.encode) | byte_mutations(seed))
    (folder / MANIFEST_NAME).write_bytes(text)
    read_or_refuse(lambda: read_manifest(folder), folder)


# ---- the calibration file -----------------------------------------------------------------------------
def calibration_seed(path: Path) -> bytes:
    from lprf.camera_model import CameraModel
    from lprf_calibration.calibration_file import Calibration

    camera = CameraModel(1296, 972, [[1800.0, 0, 648], [0, 1800.0, 486], [0, 0, 1]], [-0.1, 0.05, 0, 0, 0], name="c")
    sections = {
        "laser_plane": {"normal": [0.0, -0.5, 0.866], "d_m": 0.25, "warnings": ["a warning"]},
        "table_axis": {"point_m": [0.01, 0.02, 0.6], "direction": [0.0, -1.0, 0.0]},
    }
    Calibration(camera, sections).write(path)
    return path.read_bytes()


@fuzz
@given(data=st.data())
def test_the_calibration_file_reader(tmp_path_factory, data):
    from lprf_calibration.calibration_file import read_calibration

    folder = tmp_path_factory.mktemp("calibration")
    path = folder / "calib.yaml"
    seed = calibration_seed(path)
    text = data.draw(yaml_mutations(yaml.safe_load(seed)).map(str.encode) | byte_mutations(seed))
    path.write_bytes(text)

    def read():
        calibration = read_calibration(path, need=("laser_plane", "table_axis"))
        return calibration.laser_plane, calibration.table_axis, calibration.camera_matrix, calibration.warnings

    read_or_refuse(read, folder)


# ---- PLY ----------------------------------------------------------------------------------------------
@fuzz
@given(data=st.data())
def test_the_ply_reader(tmp_path_factory, data):
    from lprf_reconstruction.ply import read_ply, write_ply

    folder = tmp_path_factory.mktemp("ply")
    path = folder / "scan.ply"
    write_ply(path, {"x": np.arange(5.0), "y": np.ones(5), "z": np.full(5, math.nan)}, comments=["a scan"])
    seed = path.read_bytes()
    header_end = seed.index(b"end_header\n")
    header_lines = [
        b"element vertex -3",
        b"element vertex",
        b"element vertex 1e99",
        b"element vertex 99999999999999999999",
        b"property",
        b"property float",
        b"property float x",
        b"property double w",
        b"format ascii 1.0",
    ]
    header_edit = st.sampled_from(header_lines).map(lambda line: seed[:header_end] + line + b"\n" + seed[header_end:])
    path.write_bytes(data.draw(byte_mutations(seed) | header_edit))
    read_or_refuse(lambda: read_ply(path), folder)


# ---- bags ---------------------------------------------------------------------------------------------
def bag_seed(folder: Path) -> Path:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from lprf.bag import BagWriter

    with BagWriter(folder / "bag") as bag:
        bag.add_topic("/text", "std_msgs/msg/String")
        for i in range(20):
            bag.write("/text", serialize_message(String(data=f"message {i}")), 1_000_000_000 + i)
    return folder / "bag"


@fuzz
@given(data=st.data())
def test_the_bag_reader(tmp_path_factory, data):
    from lprf.bag import BagReader

    folder = tmp_path_factory.mktemp("bag")
    bag = bag_seed(folder)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(data.draw(byte_mutations(mcap.read_bytes())))

    def read():
        reader = BagReader(bag)
        for _ in reader.messages(list(reader.topics)):
            pass

    read_or_refuse(read, folder)


# ---- profiles and their parameter files ---------------------------------------------------------------
def profile_seed(folder: Path) -> tuple[Path, Path]:
    """A copy of the sim profile and its parameter file in `folder`."""
    from lprf_bringup.bringup import profile_path

    profile = profile_path("sim")
    data = yaml.safe_load(profile.read_text())
    shutil.copy(profile.parent / data["parameters"], folder / data["parameters"])
    shutil.copy(profile, folder / "rig.yaml")
    return folder / "rig.yaml", folder / data["parameters"]


@fuzz
@given(data=st.data(), which=st.sampled_from(["profile", "parameters"]))
def test_the_profile_and_parameter_file_readers(tmp_path_factory, data, which):
    from lprf_bringup.bringup import load_profile

    folder = tmp_path_factory.mktemp("profile")
    profile, parameters = profile_seed(folder)
    target = profile if which == "profile" else parameters
    seed = target.read_bytes()
    target.write_bytes(data.draw(yaml_mutations(yaml.safe_load(seed)).map(str.encode) | byte_mutations(seed)))
    read_or_refuse(lambda: load_profile(str(profile), folder / "run", folder / "out", "rig_a"), folder)
