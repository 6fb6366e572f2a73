"""``hybridsmm.io.atomic_write``: all-or-nothing replacement, refusal, cleanup."""

from __future__ import annotations

import pytest

from hybridsmm.exceptions import ArtifactExistsError, DataError, HybridSMMError
from hybridsmm.io import atomic_write


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "sub" / "a.bin"  # the folder is created
    with atomic_write(path) as fh:
        fh.write(b"one")
    with atomic_write(path) as fh:
        fh.write(b"two")
        assert path.read_bytes() == b"one"  # the old file stays until the block ends
    assert path.read_bytes() == b"two"
    assert [p.name for p in path.parent.iterdir()] == ["a.bin"]
    with atomic_write(tmp_path / "t.txt", "w") as fh:
        fh.write("π\n")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "π\n"


def test_atomic_write_failure_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("old")

    class Boom(Exception):
        pass

    with pytest.raises(Boom), atomic_write(path, "w") as fh:
        fh.write("half")
        raise Boom
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_atomic_write_refuses_to_overwrite_unless_asked(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"user's")
    with pytest.raises(ArtifactExistsError, match="overwrite=True") as info:
        with atomic_write(path, overwrite=False) as fh:
            fh.write(b"x")
    assert isinstance(info.value, FileExistsError) and isinstance(info.value, HybridSMMError)
    with (
        pytest.raises(DataError, match="exists"),
        atomic_write(path, overwrite=False, exists_error=DataError),
    ):
        pass
    assert path.read_bytes() == b"user's"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]
    with pytest.raises(ValueError, match="mode"), atomic_write(path, "a"):
        pass


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    import os
    import subprocess
    import sys

    from hybridsmm.io import remove_stale_temporaries

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    pid = int(dead.stdout)
    stale = tmp_path / f".cell.json.{pid}.abcd1234.tmp"
    live = tmp_path / f".cell.json.{os.getpid()}.abcd1234.tmp"
    other = tmp_path / ".notes.tmp"
    for p in (stale, live, other):
        p.write_text("x")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert live.exists() and other.exists() and not stale.exists()
