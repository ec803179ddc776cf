"""The REST path end to end, as a user would walk it (for ``make demo``).

``python -m placeit.api.demo --out DIR`` starts ``placeit serve`` (API + one worker,
SQLite and a data folder under ``DIR``), creates an API key, then over HTTP: uploads a
mesh (a 6 cm cube, written here), creates a scenario putting it on the built-in table,
submits a small job, follows its server-sent events, downloads ``placements.parquet``
and the robust-only subset, reads them with pyarrow and prints a summary — then stops
the server. Only the standard library speaks HTTP here, so the snippet is easy to copy.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path
from typing import Any


class Client:
    """A minimal JSON/multipart/SSE client over urllib.

    Args:
        base_url: e.g. ``http://127.0.0.1:8000``.
        key: The API key.
    """

    def __init__(self, base_url: str, key: str) -> None:
        self.base_url = base_url.rstrip("/")
        self.key = key

    def _request(
        self, method: str, path: str, body: bytes | None = None, ctype: str | None = None
    ) -> Any:
        req = urllib.request.Request(f"{self.base_url}{path}", data=body, method=method)
        req.add_header("Authorization", f"Bearer {self.key}")
        if ctype:
            req.add_header("Content-Type", ctype)
        return urllib.request.urlopen(req, timeout=60)

    def json(self, method: str, path: str, payload: Any = None) -> Any:
        """Sends JSON (if any) and returns the decoded JSON answer."""
        body = None if payload is None else json.dumps(payload).encode()
        ctype = None if payload is None else "application/json"
        with self._request(method, path, body, ctype) as r:
            return json.loads(r.read())

    def upload(self, filename: str, data: bytes) -> Any:
        """``POST /v1/meshes`` with one multipart ``file`` part."""
        boundary = uuid.uuid4().hex
        body = (
            (
                f'--{boundary}\r\nContent-Disposition: form-data; name="file"; '
                f'filename="{filename}"\r\nContent-Type: application/octet-stream\r\n\r\n'
            ).encode()
            + data
            + f"\r\n--{boundary}--\r\n".encode()
        )
        with self._request(
            "POST", "/v1/meshes", body, f"multipart/form-data; boundary={boundary}"
        ) as r:
            return json.loads(r.read())

    def download(self, path: str, dest: Path) -> int:
        """Streams a file to ``dest``; returns its size."""
        size = 0
        with self._request("GET", path) as r, dest.open("wb") as fh:
            while chunk := r.read(1 << 20):
                fh.write(chunk)
                size += len(chunk)
        return size

    def events(self, path: str) -> Any:
        """Yields ``(event, data)`` of a server-sent-events stream until it ends."""
        with self._request("GET", path) as r:
            kind = None
            for raw in r:
                line = raw.decode().rstrip("\r\n")
                if line.startswith("event: "):
                    kind = line[len("event: ") :]
                elif line.startswith("data: ") and kind:
                    yield kind, json.loads(line[len("data: ") :])
                    if kind in ("end", "timeout"):
                        return


def _cube_stl(side: float) -> bytes:
    import trimesh

    return bytes(trimesh.creation.box((side, side, side)).export(file_type="stl"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(
    out: Path,
    *,
    budget: int,
    executor: str,
    method: str = "contact_me_rand",
    port: int | None = None,
) -> dict[str, Any]:
    """Runs the demo; returns its summary."""
    import pyarrow.parquet as pq

    from placeit.api.keys_cli import create_key

    out = out.absolute()
    data_dir = out / "placeit-data"
    key = create_key(f"demo-{uuid.uuid4().hex[:8]}", data_dir=data_dir)["key"]
    port = port or _free_port()
    base = f"http://127.0.0.1:{port}"
    code = (
        "import sys; from placeit.api.serve import main; "
        f"sys.exit(main(port={port}, data_dir={str(data_dir)!r}, executor={executor!r}, "
        "lease_seconds=6.0, log_level='warning'))"
    )
    server = subprocess.Popen([sys.executable, "-c", code], env={**os.environ})
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                with urllib.request.urlopen(f"{base}/readyz", timeout=2) as r:
                    if r.status == 200:
                        break
            except (urllib.error.URLError, OSError):
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("placeit serve did not start")
            time.sleep(0.5)
        api = Client(base, key)
        mesh = api.upload("cube.stl", _cube_stl(0.06))
        scenario = api.json(
            "POST",
            "/v1/scenarios",
            {
                "name": "cube-on-table",
                "object": {"mesh_id": mesh["id"], "mass": 0.2},
                "support": {"builtin": "table"},
            },
        )
        job = api.json(
            "POST",
            "/v1/jobs",
            {"scenario_id": scenario["id"], "method": method, "budget": budget},
        )
        for kind, event in api.events(f"/v1/jobs/{job['id']}/events"):
            print(
                f"{kind}: {event.get('status')} {event.get('evaluations', '')}"
                f"/{event.get('budget', '')}",
                file=sys.stderr,
            )
        final = api.json("GET", f"/v1/jobs/{job['id']}")
        if final["status"] != "succeeded":
            raise RuntimeError(f"the job ended {final['status']}: {final.get('last_error')}")
        ds = final["dataset_id"]
        placements = out / "placements.parquet"
        robust = out / "placements-robust.parquet"
        api.download(f"/v1/datasets/{ds}/files/placements.parquet", placements)
        api.download(f"/v1/datasets/{ds}/files/placements.parquet?robust=true", robust)
        table = pq.read_table(placements)
        return {
            "mesh_id": mesh["id"],
            "job_id": job["id"],
            "dataset_id": ds,
            "evaluations": final["evaluations"],
            "coverage": final["coverage"],
            "placements": table.num_rows,
            "robust": pq.read_table(robust).num_rows,
            "columns": table.column_names[:12],
            "files": [str(placements), str(robust)],
        }
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(90)
        except subprocess.TimeoutExpired:
            server.kill()


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; prints the summary as JSON on the last line."""
    parser = argparse.ArgumentParser(description="The Placeit REST path, end to end.")
    parser.add_argument("--out", type=Path, default=Path("demo-out/rest"))
    parser.add_argument("--budget", type=int, default=2000)
    parser.add_argument("--executor", default="auto", help="auto, local, ray or ray-task")
    parser.add_argument("--method", default="contact_me_rand")
    parser.add_argument("--port", type=int, default=None)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    summary = run(
        args.out, budget=args.budget, executor=args.executor, method=args.method, port=args.port
    )
    sys.stdout.write(json.dumps(summary) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
