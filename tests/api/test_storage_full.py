"""A full disk while serving answers 507 ``storage_full``, never a false alarm (issue 32 §6).

The data folder is a real 8 MiB tmpfs, filled to the last byte by a filler file after the
dataset is published, so every write the server attempts meets a real ``ENOSPC`` (no
mock). The catalogue lives outside it: this is the data disk filling, not the
database's. A filtered download used to answer 409 ``dataset_corrupt`` (the dataset is
intact: only the scratch file could not be written), a bundle and a mesh upload 500.
Freeing the space makes the same requests work, which shows nothing was damaged.

Needs root (``mount -t tmpfs``); the module is skipped, saying why, when mounting fails.
"""

from __future__ import annotations

import errno
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from placeit.catalog import Dataset
from placeit.schemas.datasets import EVALUATIONS_FILE, PLACEMENTS_FILE
from tests.api.api_testing import Harness, cube_obj, error_of, make_settings, running_app

TMPFS_SIZE = "8m"
"""Room for the dataset (≈ 1.4 MB) and a bundle of it: the bundle stages a copy of the
files and then zips them, ≈ 2× the dataset."""
FILLER = "filler.bin"


def _mount_tmpfs(folder: Path) -> None:
    """Mounts a small tmpfs on ``folder``, or skips the module with the reason."""
    if os.geteuid() != 0:
        pytest.skip("a real full disk needs root to mount a small tmpfs (mount -t tmpfs)")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={TMPFS_SIZE}", "tmpfs", str(folder)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs on {folder}: {done.stderr.strip() or done.returncode}")


def _fill(root: Path) -> None:
    """Writes a filler file until the file system is full (a real ENOSPC)."""
    chunk = b"\0" * 65536
    try:
        with open(root / FILLER, "wb") as fh:
            while True:
                fh.write(chunk)
                fh.flush()
    except OSError as exc:
        if exc.errno != errno.ENOSPC:
            raise
    probe = root / "probe"
    with pytest.raises(OSError) as caught, open(probe, "wb") as fh:
        fh.write(b"\0" * 8192)
    probe.unlink(missing_ok=True)
    assert caught.value.errno == errno.ENOSPC


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Harness, Dataset]]:
    """An app whose data folder is a tmpfs, with one published dataset."""
    base = tmp_path_factory.mktemp("storage-full")
    data = base / "data"
    data.mkdir()
    _mount_tmpfs(data)
    try:
        settings = make_settings(data, database_url=f"sqlite:///{base / 'catalog.sqlite'}")
        with running_app(settings) as api:
            dataset = api.register_dataset("alice", placements=400, evaluations=4000)
            yield api, dataset
    finally:
        subprocess.run(["umount", "-l", str(data)], check=False)


@pytest.fixture
def disk_full(full: tuple[Harness, Dataset]) -> Iterator[tuple[Harness, Dataset]]:
    """The data folder full to the last byte for one test; freed after it."""
    api, dataset = full
    _fill(api.ctx.layout.root)
    try:
        yield api, dataset
    finally:
        (api.ctx.layout.root / FILLER).unlink()


def _assert_storage_full(response: object) -> None:
    assert response.status_code == 507, response.text  # type: ignore[attr-defined]
    error = error_of(response)
    assert error["code"] == "storage_full"
    assert "disk" in error["message"] and "full" in error["message"]


def _scratch_is_empty(api: Harness) -> bool:
    folders = (api.ctx.scratch_dir, api.ctx.staging_dir)
    return all(not f.is_dir() or not any(f.iterdir()) for f in folders)


def test_a_filtered_download_on_a_full_disk_is_507_not_corrupt(
    disk_full: tuple[Harness, Dataset],
) -> None:
    api, dataset = disk_full
    url = f"/v1/datasets/{dataset.id}/files/{EVALUATIONS_FILE}"
    r = api.client.get(url, headers=api.auth(), params={"status": "success"})
    _assert_storage_full(r)
    assert _scratch_is_empty(api)
    listed = api.client.get("/v1/datasets", headers=api.auth()).json()["items"]
    assert [d["state"] for d in listed] == ["ok"]
    # Reading needs no space: the unfiltered file is still served.
    plain = api.client.get(url, headers=api.auth())
    assert plain.status_code == 200, plain.text


def test_a_bundle_on_a_full_disk_is_507(disk_full: tuple[Harness, Dataset]) -> None:
    api, dataset = disk_full
    r = api.client.get(f"/v1/datasets/{dataset.id}/bundle.zip", headers=api.auth())
    _assert_storage_full(r)
    assert _scratch_is_empty(api)


def test_a_mesh_upload_on_a_full_disk_is_507_and_stores_nothing(
    disk_full: tuple[Harness, Dataset],
) -> None:
    api, _ = disk_full
    before = api.counts()
    r = api.upload("cube.obj", cube_obj() * 4)
    _assert_storage_full(r)
    assert api.counts() == before
    assert _scratch_is_empty(api)


def test_the_same_requests_work_once_space_is_freed(full: tuple[Harness, Dataset]) -> None:
    api, dataset = full
    url = f"/v1/datasets/{dataset.id}/files/{PLACEMENTS_FILE}"
    assert api.client.get(url, headers=api.auth(), params={"robust": "true"}).status_code == 200
    bundle = api.client.get(f"/v1/datasets/{dataset.id}/bundle.zip", headers=api.auth())
    assert bundle.status_code == 200, bundle.text
    assert api.upload("cube.obj", cube_obj()).status_code == 201
    assert _scratch_is_empty(api)
