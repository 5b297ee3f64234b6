"""lprf.manifest: a manifest names files in its own folder, so that a check of the folder holds for them."""

import pytest

from lprf.manifest import Manifest, ManifestError, ManifestFrame, read_manifest


@pytest.mark.parametrize(
    "field, name",
    [("image", "../outside.png"), ("laser_off", "sub/../../outside.png"), ("truth", "ABSOLUTE")],
)
def test_a_name_that_leads_out_of_the_folder_is_refused(tmp_path, field, name):
    folder = tmp_path / "data"
    folder.mkdir()
    (folder / "sub").mkdir()
    (tmp_path / "outside.png").write_bytes(b"")  # the files exist: only where they lie is wrong
    (folder / "in.png").write_bytes(b"")
    frame = ManifestFrame(image="in.png")
    setattr(frame, field, str(tmp_path / "outside.png") if name == "ABSOLUTE" else name)
    Manifest(frames=[frame]).write(folder)
    with pytest.raises(ManifestError, match=r"frame 0 names .*outside the folder.*copy or link"):
        read_manifest(folder)


def test_names_in_subfolders_and_symlinks_inside_are_read(tmp_path):
    folder = tmp_path / "data"
    (folder / "views").mkdir(parents=True)
    (folder / "views" / "a.png").write_bytes(b"")
    (tmp_path / "shared.png").write_bytes(b"")
    (folder / "b.png").symlink_to(tmp_path / "shared.png")  # a link the folder's owner put there is followed
    Manifest(frames=[ManifestFrame(image="views/a.png"), ManifestFrame(image="b.png")]).write(folder)
    assert [f.image for f in read_manifest(folder).frames] == ["views/a.png", "b.png"]


def test_a_name_too_long_for_the_file_system_is_an_error_not_a_traceback(tmp_path):
    Manifest(frames=[ManifestFrame(image="n" * 300 + ".png")]).write(tmp_path)
    # Python 3.11's is_file passes ENAMETOOLONG on; later ones answer False, and the name is then missing.
    with pytest.raises(ManifestError, match=r"n{80}.*(cannot be read \(File name too long\)|missing)"):
        read_manifest(tmp_path)
