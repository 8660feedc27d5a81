"""io.atomic.atomic_path: the file appears whole under its name, with open()'s mode, or not at all."""
import os

import pytest

from mixerlab.io.atomic import atomic_path, temporaries


def test_the_temporary_is_hidden_beside_the_file_and_replaces_it(tmp_path):
    path = tmp_path / "out.json"
    path.write_text("old")
    with atomic_path(path) as tmp:
        assert temporaries(path) == [tmp] and tmp.read_text() == ""
        tmp.write_text("new")
        assert path.read_text() == "old"
    assert path.read_text() == "new" and os.listdir(tmp_path) == ["out.json"]


def test_the_mode_is_that_of_open_less_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        with atomic_path(tmp_path / "a") as tmp:
            tmp.write_text("a")
        with atomic_path(tmp_path / "b", mode=0o600) as tmp:
            tmp.write_text("b")
    finally:
        os.umask(old)
    assert (tmp_path / "a").stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "b").stat().st_mode & 0o777 == 0o600


def test_a_failed_block_leaves_the_file_as_it_was_and_no_temporary(tmp_path):
    path = tmp_path / "out.json"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["out.json"]
