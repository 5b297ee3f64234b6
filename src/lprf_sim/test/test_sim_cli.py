"""`lprf sim`: bad input is one clear line and exit code 2; a render writes frames, truth and a manifest."""

import subprocess
import sys

import pytest


@pytest.mark.parametrize(
    "args, message",
    [
        (["sim", "render", "cube", "--out", "{tmp}/a", "--set", "focal_length_mm=-12"], "focal length"),
        (["sim", "render", "cube", "--out", "{tmp}/a", "--set", "laser.azimuth_deg=0"], "camera centre"),
        (
            ["sim", "render", "cube", "--out", "{tmp}/a", "--place", "2,0,0", "--scale", "0.1"],
            "outside the camera's view",
        ),
        (["sim", "render", "cube", "--out", "{tmp}/a", "--set", "nonsense"], "NAME=VALUE"),
        (["sim", "render", "cube", "--out", "{tmp}/a", "--angles", "0:10:-1"], "--angles"),
    ],
)
def test_cli_bad_input_gets_a_clear_error(tmp_path, args, message):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    result = subprocess.run([sys.executable, "-m", "lprf.cli", *args], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert message in result.stderr


@pytest.mark.slow
def test_sim_render_writes_frames_truth_and_manifest(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "lprf.cli",
            "sim",
            "render",
            "board",
            "--out",
            str(tmp_path),
            "--scale",
            "0.2",
            "--laser",
            "pair",
            "--angles",
            "0,10",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    from lprf.manifest import read_manifest

    manifest = read_manifest(tmp_path)
    assert manifest.board == {"cols": 8, "rows": 7, "square_mm": 35.0}
    assert [f.table_angle_deg for f in manifest.frames] == [0.0, 10.0]
    assert all(f.laser_off and f.truth for f in manifest.frames)
    assert not list(tmp_path.glob("*.part"))
