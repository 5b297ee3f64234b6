"""The calibration file's reader on hand-edited files: any value in any of the fields its readers take is
either read or refused with a CalibrationError naming the field; no other exception escapes."""

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings, strategies as st

from lprf.camera_model import CameraModel
from lprf.errors import LprfError
from lprf_calibration.calibration_file import Calibration, read_calibration

FIELDS = [
    ("camera", "intrinsic_std"),
    ("camera", "intrinsic_covariance"),
    ("laser_plane", "normal"),
    ("laser_plane", "d_m"),
    ("table_axis", "point_m"),
    ("table_axis", "direction"),
    ("camera", "warnings"),
    ("laser_plane", "warnings"),
]
NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def valid_file(path):
    cov = np.diag(np.arange(1.0, 10.0) ** 2) * 1e-4
    calibration = Calibration(
        CameraModel(640, 480, [[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], [0.1, 0, 0, 0, 0], name="c"),
        {
            "camera": {
                "intrinsic_std": dict(zip(NAMES, np.sqrt(np.diag(cov)).tolist())),
                "intrinsic_covariance": cov.tolist(),
            },
            "laser_plane": {"normal": [0.0, 0.6, 0.8], "d_m": -0.3},
            "table_axis": {"point_m": [0, 0, 0.5], "direction": [0, -1.0, 0]},
        },
    )
    calibration.write(path)
    return yaml.safe_load(path.read_text())


values = st.recursive(
    st.none()
    | st.booleans()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.integers()
    | st.integers(10**300, 10**400)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=10) | st.dictionaries(st.sampled_from(NAMES + ("x",)), inner, max_size=9),
    max_leaves=100,
)


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    field=st.sampled_from(FIELDS + [(section, None) for section in ("camera", "laser_plane", "table_axis")]),
    value=values,
)
@example(field=("laser_plane", "d_m"), value=[False])  # a list of one number is not the number
@example(field=("laser_plane", "normal"), value=[[0.0, 0.0, 1.0]])
@example(field=("laser_plane", "warnings"), value=3)  # was a TypeError in every scan's reading of it
def test_any_value_in_a_field_is_read_or_refused_with_its_name(tmp_path, field, value):
    """A field (or, with key None, a whole section) replaced by any YAML value."""
    path = tmp_path / "cal.yaml"
    data = valid_file(path)
    section, key = field
    if key is None:
        data["lprf"][section] = value
    else:
        data["lprf"][section][key] = value
    path.write_text(yaml.safe_dump(data))
    try:
        calibration = read_calibration(path)
        for name in (
            "camera_matrix",
            "distortion",
            "intrinsic_std",
            "intrinsic_cov",
            "laser_plane",
            "table_axis",
            "warnings",
        ):
            getattr(calibration, name)
    except LprfError as exc:
        assert (f"lprf.{section}" if key is None else f"lprf.{section}.{key}") in str(exc), str(exc)
