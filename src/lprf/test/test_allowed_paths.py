"""lprf.allowed_paths: a request's path is taken only under an allowed root, after `..` and symlinks."""

from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from lprf.allowed_paths import check_within
from lprf.errors import LprfError


@pytest.fixture
def tree(tmp_path):
    """root/ (allowed) with a symlink out and one within; outside/ and root2/ (a name that extends root's)."""
    root, outside = tmp_path / "root", tmp_path / "outside"
    (root / "sub").mkdir(parents=True)
    outside.mkdir()
    (tmp_path / "root2").mkdir()
    (root / "out").symlink_to(outside)
    (root / "in").symlink_to(root / "sub")
    (outside / "back").symlink_to(root / "sub")
    return tmp_path


@pytest.mark.parametrize(
    "path, leads_to",  # where the path leads, under tmp_path; None: refused
    [
        ("root/scan.ply", "root/scan.ply"),  # need not exist
        ("root/new/folder/scan.ply", "root/new/folder/scan.ply"),
        ("root", "root"),
        ("root/sub/../scan.ply", "root/scan.ply"),
        ("root/in/scan.ply", "root/sub/scan.ply"),  # a symlink that stays within
        ("outside/back/scan.ply", "root/sub/scan.ply"),  # named outside, but it leads in: what is written is inside
        ("root/../outside/scan.ply", None),
        ("root/sub/../../scan.ply", None),
        ("root/out/scan.ply", None),  # a symlink that leads out
        ("root/out/../scan.ply", None),  # `..` after a symlink climbs from its target, as the kernel does
        ("root2/scan.ply", None),  # a sibling whose name begins with the root's
        ("outside", None),
        ("/etc/passwd", None),
    ],
)
def test_paths_are_judged_by_where_they_lead(tree, path, leads_to):
    target = tree / path if not path.startswith("/") else path
    if leads_to:
        assert check_within(target, [tree / "root"], "path") == tree.resolve() / leads_to
    else:
        with pytest.raises(LprfError, match="outside the folders this node may read and write"):
            check_within(target, [tree / "root"], "path")


def test_a_symlink_loop_is_judged_where_it_is_written_and_a_path_too_long_is_refused(tree):
    (tree / "root" / "loop").symlink_to(tree / "root" / "loop")
    # The kernel cannot follow the loop, and a swap of it for a link out later would lead the request's text
    # elsewhere: the node writes the path returned, where realpath's `..` took it, inside.
    assert (
        check_within(tree / "root" / "loop" / ".." / "a.ply", [tree / "root"], "path") == tree.resolve() / "root/a.ply"
    )
    with pytest.raises(LprfError, match="outside the folders"):
        check_within(tree / "root" / "loop" / ".." / ".." / "outside" / "a.ply", [tree / "root"], "path")
    deep = Path(tree / "root", *["d" * 250] * 17, "a.ply")  # every name allowed, the whole over 4096 bytes
    with pytest.raises(LprfError, match="4096 bytes or more"):
        check_within(deep, [tree / "root"], "path")


def test_the_refusal_says_where_the_path_leads_and_how_to_allow_it(tree):
    with pytest.raises(LprfError) as refused:
        check_within(tree / "root" / "out" / "a.yaml", [tree / "root"], "output_path")
    text = str(refused.value)
    assert text.startswith("output_path ") and f"leads to {tree / 'outside' / 'a.yaml'}" in text
    assert str(tree / "root") in text and "allowed_roots" in text


def test_relative_paths_resolve_from_the_working_folder(tree, monkeypatch):
    monkeypatch.chdir(tree / "root")
    assert check_within("sub/a.ply", ["."], "path") == tree / "root" / "sub" / "a.ply"
    with pytest.raises(LprfError):
        check_within("../a.ply", ["."], "path")


def test_no_root_allows_nothing_and_empty_or_nul_paths_are_refused(tree):
    with pytest.raises(LprfError, match="none is set"):
        check_within(tree / "root" / "a", [], "path")
    with pytest.raises(LprfError, match="empty"):
        check_within("", [tree / "root"], "path")
    with pytest.raises(LprfError, match="NUL"):
        check_within("root/a\x00b", [tree / "root"], "path")
    with pytest.raises(LprfError, match="longer than 255 bytes"):
        check_within(tree / "root" / ("n" * 256) / "a.ply", [tree / "root"], "path")


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_any_text_is_judged_with_a_clear_error_or_taken_inside(tmp_path_factory, text):
    root = tmp_path_factory.getbasetemp() / "fuzz_root"
    root.mkdir(exist_ok=True)
    try:
        taken = check_within(root / text if text else text, [root], "path")
    except LprfError:
        return
    assert taken == root.resolve() or taken.is_relative_to(root.resolve())
