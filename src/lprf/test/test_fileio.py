import pytest

from lprf.fileio import atomic_path, write_json, write_text


def test_write_replaces_whole_file(tmp_path):
    target = tmp_path / "sub" / "calib.yaml"
    write_text(target, "first\n")
    write_text(target, "second\n")
    assert target.read_text() == "second\n"
    assert [p.name for p in target.parent.iterdir()] == ["calib.yaml"]


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "scan.json"
    write_json(target, {"points": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text('{"points": 2, "trunc')
            raise RuntimeError("disk full")
    assert target.read_text().strip() == '{\n "points": 1\n}'
    assert [p.name for p in tmp_path.iterdir()] == ["scan.json"]
