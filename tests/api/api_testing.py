"""Helpers for the REST API tests: an app harness, mesh files, fake datasets.

Named uniquely (like ``tests/catalog/catalog_testing.py``) so it imports unambiguously.
"""

from __future__ import annotations

import dataclasses
import io
import json
import struct
import zipfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import trimesh
from fastapi.testclient import TestClient

from placeit.api.context import ApiContext
from placeit.api.main import create_app
from placeit.api.settings import Settings
from placeit.catalog import Dataset, DatasetRecord, upgrade
from placeit.datasets.catalogue import dataset_record
from placeit.datasets.files import with_metadata, write_parquet_atomic
from placeit.schemas.datasets import (
    EVALUATIONS_FILE,
    EVALUATIONS_SCHEMA,
    PLACEMENTS_FILE,
    PLACEMENTS_SCHEMA,
)
from placeit.schemas.enums import Status

SMALL_UPLOAD_LIMIT = 256 * 1024
"""Upload limit of the test apps, so oversized bodies are cheap to send."""


# --------------------------------------------------------------------- meshes


def cube(side: float = 0.05) -> trimesh.Trimesh:
    return trimesh.creation.box((side, side, side))


def cube_stl(side: float = 0.05) -> bytes:
    return bytes(cube(side).export(file_type="stl"))


def cube_obj(side: float = 0.05, header: str = "") -> bytes:
    text = cube(side).export(file_type="obj")
    return (header + text).encode()


def cube_ply_binary(side: float = 0.05) -> bytes:
    return bytes(cube(side).export(file_type="ply", encoding="binary"))


def cube_glb(side: float = 0.05) -> bytes:
    return bytes(trimesh.Scene(cube(side)).export(file_type="glb"))


def ply_header(vertices: int, faces: int, *, fmt: str = "binary_little_endian") -> bytes:
    return (
        f"ply\nformat {fmt} 1.0\nelement vertex {vertices}\nproperty float x\n"
        f"property float y\nproperty float z\nelement face {faces}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode()


def obj_with_nan() -> bytes:
    return b"v 0 0 0\nv 0.05 0 0\nv 0 nan 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def flat_obj() -> bytes:
    """A 10 cm square of two triangles: zero thickness, zero volume."""
    return b"v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nf 1 2 3\nf 1 3 4\n"


def gltf_external_uri(uri: str = "../../etc/passwd") -> bytes:
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"uri": uri, "byteLength": 36}],
        "bufferViews": [{"buffer": 0, "byteLength": 36}],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": 3,
                "type": "VEC3",
                "min": [0, 0, 0],
                "max": [1, 1, 0],
            }
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
    }
    return json.dumps(doc).encode()


def zip_bomb(expanded_mb: int = 64) -> bytes:
    """A zip whose single member inflates ~1000× (never expanded by the server)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("mesh.obj", b"\0" * (expanded_mb << 20))
    return buffer.getvalue()


def big_stl(subdivisions: int = 6) -> bytes:
    """An icosphere STL with 20·4^n faces (n=6: 81 920 faces, ~4 MB)."""
    return bytes(
        trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05).export(file_type="stl")
    )


def multipart_body(
    boundary: str, parts: list[tuple[str, str | None, bytes]], *, close: bool = True
) -> bytes:
    """A hand-built multipart/form-data body of ``(field, filename, data)`` parts."""
    out = bytearray()
    for name, filename, data in parts:
        disposition = f'form-data; name="{name}"'
        if filename is not None:
            disposition += f'; filename="{filename}"'
        out += f"--{boundary}\r\nContent-Disposition: {disposition}\r\n".encode()
        out += b"Content-Type: application/octet-stream\r\n\r\n" + data + b"\r\n"
    if close:
        out += f"--{boundary}--\r\n".encode()
    return bytes(out)


# ------------------------------------------------------------------- datasets


def synthetic_table(schema: pa.Schema, n: int, rng: np.random.Generator) -> pa.Table:
    """A table with the real dataset schema and plausible random values (vectorised)."""
    columns: list[pa.Array] = []
    statuses = [s.value for s in Status]
    for f in schema:
        t = f.type
        if f.name == "status":
            codes = rng.integers(0, len(statuses), n)
            columns.append(pa.array(np.asarray(statuses, dtype=object)[codes], type=t))
        elif f.name in ("scenario", "method"):
            columns.append(
                pa.array(["cube-on-table" if f.name == "scenario" else "rand_sample"] * n, type=t)
            )
        elif f.name == "robust":
            columns.append(pa.array(rng.random(n) < 0.5, type=t))
        elif f.name.startswith(("quat_", "init_quat_")):
            columns.append(pa.array(rng.uniform(-1, 1, n), type=t))
        elif pa.types.is_boolean(t):
            columns.append(pa.array(rng.random(n) < 0.5, type=t))
        elif pa.types.is_floating(t):
            columns.append(pa.array(rng.normal(size=n), type=t))
        elif pa.types.is_integer(t):
            columns.append(pa.array(np.arange(n) % (2**31 - 1), type=t))
        elif pa.types.is_list(t):
            values = pa.array(rng.uniform(-1, 1, n * 6))
            offsets = pa.array(np.arange(0, 6 * n + 1, 6, dtype=np.int32))
            columns.append(pa.ListArray.from_arrays(offsets, values).cast(t))
        else:
            raise TypeError(f"no generator for {f.name}: {t}")
    return pa.Table.from_arrays(columns, schema=schema)


# -------------------------------------------------------------------- harness


@dataclass
class Harness:
    """A running app (TestClient with its lifespan) and API keys for three tenants."""

    client: TestClient
    ctx: ApiContext
    keys: dict[str, str]
    key_ids: dict[str, str]
    _rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def auth(self, who: str = "alice") -> dict[str, str]:
        return {"Authorization": f"Bearer {self.keys[who]}"}

    def upload(
        self,
        filename: str,
        data: bytes,
        *,
        who: str = "alice",
        scale: float | None = None,
        content_type: str = "application/octet-stream",
    ) -> Any:
        params = {} if scale is None else {"scale": scale}
        return self.client.post(
            "/v1/meshes",
            headers=self.auth(who),
            params=params,
            files={"file": (filename, data, content_type)},
        )

    def counts(self) -> dict[str, Any]:
        """Rows and files that an accepted request would add."""
        counts = self.ctx.catalogue.row_counts()
        rows = {name: counts[name] for name in ("meshes", "mesh_owners", "scenarios", "jobs")}
        meshes = self.ctx.layout.meshes
        staging = self.ctx.staging_dir
        return {
            **rows,
            "mesh_files": sorted(p.name for p in meshes.iterdir()) if meshes.is_dir() else [],
            "staging_files": sorted(p.name for p in staging.iterdir()) if staging.is_dir() else [],
        }

    def register_dataset(
        self,
        who: str = "alice",
        *,
        placements: int = 60,
        evaluations: int = 240,
        fingerprints: bool = True,
    ) -> Dataset:
        """A succeeded job with real Parquet files, as a worker would publish it.

        ``fingerprints=False`` records the files as a catalogue from before issue 17
        did (no stat fingerprint: the API must hash them before trusting them).
        """
        ctx = self.ctx
        owner = self.key_ids[who]
        spec = {"scenario": {"name": "cube-on-table"}, "method": "rand_sample", "seed": 3}
        job = ctx.queue.submit(spec, owner=owner, budget=evaluations)
        claimed = ctx.queue.claim("test-worker", 60.0)
        assert claimed is not None and claimed.id == job.id, "another job was queued"
        folder = ctx.layout.datasets / f"ds-{job.id}"
        meta = {"schema_version": "1.0", "scenario": {"name": "cube-on-table"}, "seed": 3}
        written = []
        for name, schema, n in (
            (PLACEMENTS_FILE, PLACEMENTS_SCHEMA, placements),
            (EVALUATIONS_FILE, EVALUATIONS_SCHEMA, evaluations),
        ):
            table = with_metadata(synthetic_table(schema, n, self._rng), meta)
            written.append(write_parquet_atomic(table, folder / name))
        files = dataset_record("unused", folder, written, {}).files
        if not fingerprints:
            files = tuple(dataclasses.replace(f, fingerprint=None) for f in files)
        record = DatasetRecord(
            path=str(folder),
            files=files,
            meta={
                "summary": {
                    "evaluations": evaluations,
                    "placements": placements,
                    "out": str(folder),
                },
                "job_spec": spec,
                "placeit": meta,
            },
        )
        done = ctx.queue.complete(job.id, claimed.attempts, dataset=record)
        assert done.dataset_id is not None
        return ctx.repo.get_dataset(done.dataset_id)


def make_settings(data_dir: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "data_dir": data_dir,
        "auth_cache_seconds": 0.0,
        "max_upload_bytes": SMALL_UPLOAD_LIMIT,
        "mesh_parse_timeout_s": 30.0,
        "mesh_parse_concurrency": 1,
        "sse_poll_interval_s": 0.05,
        "sse_keepalive_s": 0.5,
    }
    values.update(overrides)
    return Settings(**values)


@contextmanager
def running_app(settings: Settings) -> Iterator[Harness]:
    """An app with alice, bob and a revoked key, run by a TestClient."""
    upgrade(settings.catalogue_url())
    app = create_app(settings)
    ctx: ApiContext = app.state.placeit
    keys: dict[str, str] = {}
    ids: dict[str, str] = {}
    for who in ("alice", "bob", "revoked"):
        created = ctx.repo.create_api_key(who)
        keys[who], ids[who] = created.key, created.key_id
    ctx.repo.revoke_api_key(ids["revoked"])
    with TestClient(app, raise_server_exceptions=False) as client:
        yield Harness(client=client, ctx=ctx, keys=keys, key_ids=ids)


def error_of(response: Any) -> Mapping[str, Any]:
    """The ``error`` object of an error response (asserting the envelope)."""
    body = response.json()
    assert set(body) == {"error"}, body
    error = body["error"]
    assert {"code", "message", "field"} <= set(error), error
    assert isinstance(error["code"], str) and error["code"], error
    assert isinstance(error["message"], str) and error["message"], error
    return error


def stl_header(count: int, body_bytes: int) -> bytes:
    """A binary STL header declaring ``count`` triangles, followed by ``body_bytes`` zeros."""
    return b"\0" * 80 + struct.pack("<I", count) + b"\0" * body_bytes
