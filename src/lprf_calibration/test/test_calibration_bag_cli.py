"""`lprf bag calibration-from-folders`: bad input is refused with the reason, and no bag is left."""

import numpy as np


def test_calibration_from_folders_refuses_bad_input_with_the_reason(tmp_path, processes):
    import cv2

    from lprf.manifest import Manifest, ManifestFrame

    laser = tmp_path / "laser"
    laser.mkdir()
    cv2.imwrite(str(laser / "laser_000.png"), np.zeros((6, 8), np.uint8))
    Manifest(frames=[ManifestFrame(image="laser_000.png", laser=True)]).write(laser)  # no laser-off frame
    missing = tmp_path / "missing"
    for folders, extra, words in (
        ([laser] * 3, ["--interval", "0"], "--interval 0: give a positive number"),
        ([laser] * 3, [], "laser frame laser_000.png has no laser_off frame"),
        ([missing, laser, laser], [], str(missing)),
    ):
        result = processes.run_lprf(
            "bag", "calibration-from-folders", *map(str, folders), "--out", str(tmp_path / "bag"), *extra
        )
        assert result.returncode == 2 and words in result.stderr and "Traceback" not in result.stderr, result.stderr
        assert not (tmp_path / "bag").exists()
