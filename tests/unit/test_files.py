"""Files written whole or not at all, and output paths refused before the work (skills/files.py)."""

import tempfile

import pytest

from skills.errors import InvalidArgument
from skills.files import check_writable, whole, write_whole


def test_whole_renames_the_written_file_onto_its_name(tmp_path):
    out = tmp_path / "table.md"
    with whole(out) as partial:
        assert partial.parent == out.parent and partial.suffix == ".md" and "partial" in partial.name
        partial.write_text("new")
    assert out.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_a_failed_write_leaves_the_old_file_and_no_partial(tmp_path):
    out = tmp_path / "table.md"
    out.write_text("old")
    with pytest.raises(RuntimeError), whole(out) as partial:
        partial.write_text("half")
        raise RuntimeError("the writer failed")
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_a_file_in_a_new_folder_and_an_existing_folder_are_writable(tmp_path):
    check_writable(tmp_path / "new" / "deeper" / "demo.hdf5")
    check_writable(tmp_path, folder=True)
    check_writable(tmp_path / "new", folder=True)
    assert list(tmp_path.iterdir()) == []                  # nothing created by the check


@pytest.mark.parametrize("target, folder, words", [
    ("a-file/demo.hdf5", False, "is a file, not a folder"),
    ("a-file/x/y/demo.hdf5", False, "is a file, not a folder"),
    ("a-file", True, "a file is in the way"),
    ("a-folder", False, "a folder is in the way"),
])
def test_a_path_that_cannot_be_written_is_refused_with_its_reason(tmp_path, target, folder, words):
    (tmp_path / "a-file").write_text("")
    (tmp_path / "a-folder").mkdir()
    with pytest.raises(InvalidArgument, match=words):
        check_writable(tmp_path / target, "--out", folder=folder)


def test_a_folder_that_refuses_files_is_refused(tmp_path, monkeypatch):
    """A read-only mount, or permissions that root alone ignores: the file system says no."""
    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(tempfile, "TemporaryFile", refused)
    with pytest.raises(InvalidArgument, match="cannot write in .*Permission denied"):
        check_writable(tmp_path / "demo.hdf5")


def test_write_whole_replaces_a_file_in_one_step(tmp_path):
    out = write_whole(tmp_path / "table.md", "new\n")
    assert out == tmp_path / "table.md" and out.read_text() == "new\n"
    write_whole(out, "newer\n")
    assert out.read_text() == "newer\n" and [p.name for p in tmp_path.iterdir()] == ["table.md"]
