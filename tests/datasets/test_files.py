"""Atomic Parquet writes: a visible file is complete; a failed write leaves nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from placeit.datasets.files import read_metadata, sha256_file, with_metadata, write_parquet_atomic


def _table(n: int = 10) -> pa.Table:
    return pa.table({"x": list(range(n)), "y": [float(i) / 3 for i in range(n)]})


def test_written_file_is_complete_and_checksummed(tmp_path: Path) -> None:
    written = write_parquet_atomic(with_metadata(_table(), {"a": 1}), tmp_path / "t.parquet")
    assert written.rows == 10
    assert written.bytes == (tmp_path / "t.parquet").stat().st_size
    assert written.sha256 == sha256_file(tmp_path / "t.parquet")
    assert pq.read_table(tmp_path / "t.parquet").num_rows == 10
    assert read_metadata(tmp_path / "t.parquet") == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["t.parquet"]


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    class BoomError(Exception):
        pass

    bad = _table()
    target = tmp_path / "t.parquet"

    def explode(*args: object, **kwargs: object) -> None:
        (tmp_path / f".t.parquet.{'0' * 32}.tmp").write_bytes(b"partial")  # what a crash leaves
        raise BoomError

    import placeit.datasets.files as files

    original = files.pq.write_table
    files.pq.write_table = explode  # type: ignore[assignment]
    try:
        with pytest.raises(BoomError):
            write_parquet_atomic(bad, target)
    finally:
        files.pq.write_table = original  # type: ignore[assignment]
    assert not target.exists()


def test_target_folder_that_is_a_file_raises_oserror(tmp_path: Path) -> None:
    blocker = tmp_path / "data"
    blocker.write_text("not a folder")
    with pytest.raises(OSError):
        write_parquet_atomic(_table(), blocker / "t.parquet")
    assert blocker.read_text() == "not a folder"


_FULL_DISK_SCRIPT = """
import resource, signal, sys
from pathlib import Path
import pyarrow as pa
from placeit.datasets.files import write_parquet_atomic
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))  # writes past 2 kB fail: EFBIG
table = pa.table({"x": list(range(100_000))})
try:
    write_parquet_atomic(table, Path(sys.argv[1]) / "t.parquet")
except OSError as exc:
    print("OSError", exc.errno)
"""


def test_full_disk_raises_and_leaves_no_file(tmp_path: Path) -> None:
    # A file-size limit makes writes fail as a full disk does (EFBIG instead of ENOSPC).
    out = subprocess.run(
        [sys.executable, "-c", _FULL_DISK_SCRIPT, str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.startswith("OSError")
    assert list(tmp_path.iterdir()) == []


def test_metadata_missing_is_a_clear_error(tmp_path: Path) -> None:
    pq.write_table(_table(), tmp_path / "plain.parquet")
    with pytest.raises(ValueError, match="not a placeit file"):
        read_metadata(tmp_path / "plain.parquet")


def test_published_folder_names_the_folder_a_staged_dataset_gets(tmp_path: Path) -> None:
    from placeit.datasets.files import published_folder

    assert published_folder(tmp_path / f".mug.partial-{'0f' * 16}") == tmp_path / "mug"
    job, dataset = "9" * 32, "d" * 32
    assert published_folder(tmp_path / f".partial-{job}-3-{dataset}") == tmp_path / dataset
    for name in ("mug", ".mug", ".mug.partial-xyz", ".partial-job", "a.partial-" + "0" * 32):
        assert published_folder(tmp_path / name) == tmp_path / name
