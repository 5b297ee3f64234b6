"""`lprf bag from-folder`: a folder without a manifest, or one naming missing files, is refused with the
reason and leaves no bag."""

import subprocess
import sys


def test_a_folder_without_a_manifest_is_refused(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "lprf.cli", "bag", "from-folder", str(tmp_path), "--out", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr and "manifest.yaml" in result.stderr


def test_manifest_naming_missing_files(tmp_path):
    (tmp_path / "manifest.yaml").write_text("frames:\n  - {image: a.png}\n  - {image: b.png, laser_off: c.png}\n")
    result = subprocess.run(
        [sys.executable, "-m", "lprf.cli", "bag", "from-folder", str(tmp_path), "--out", str(tmp_path / "bag")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "3 missing file(s): a.png, b.png, c.png" in result.stderr
    assert not (tmp_path / "bag").exists()
