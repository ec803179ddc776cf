"""A sandbox for parsing untrusted meshes: one fork per upload, with hard limits.

The API process never parses an upload itself. :class:`MeshChecker` keeps up to
``concurrency`` *sandbox servers*: small single-threaded processes started with
``python -m placeit.api.mesh_sandbox`` (a fresh interpreter: no copy of the API's
sockets, threads or main module) that import the mesh library once. For every upload
the server forks a child that

* lowers its limits: address space (``RLIMIT_AS`` = start-up size + the allowance),
  CPU time (``RLIMIT_CPU``), no core dumps;
* makes PIL refuse any image over the texture limit (``Image.MAX_IMAGE_PIXELS``);
* reads the staged file, runs :func:`placeit.api.mesh_check.inspect_and_validate`
  (references, counts, texture sizes from their headers then a bounded decode,
  resolver-free parse, geometry validation);
* writes one JSON result to a pipe and exits.

The server kills the child when the wall-clock timeout passes, and answers the API
with one JSON line: ``{"status": "ok", "report": …}``, ``{"status": "rejected", …}``,
``{"status": "timeout"}`` or ``{"status": "crashed", "signal": n}``. Forking a
single-threaded server is safe and takes milliseconds; the interpreter start-up
(≈ 1 s) is paid once per server. A server that misbehaves is killed and restarted.

Protocol (one JSON object per line on the server's stdin/stdout)::

    → {"path", "format", "sha256", "scale", "max_vertices", "max_faces",
       "memory_bytes", "cpu_seconds", "timeout_s"}
    ← {"status": "ok", "report": {...}} | {"status": "rejected", "http_status",
       "code", "message"} | {"status": "timeout"} | {"status": "crashed", "signal"}
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from placeit.api.mesh_check import MeshRejected

logger = logging.getLogger(__name__)

READY = b"ready\n"
MAX_RESULT_BYTES = 4 << 20


# ------------------------------------------------------------------ the server


def _vm_bytes() -> int:
    """This process's current virtual size (bytes), from /proc; 0 if unknown."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _limit_resources(memory_bytes: int, cpu_seconds: float) -> None:
    import resource

    limit = _vm_bytes() + int(memory_bytes)
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    cpu = max(1, math.ceil(cpu_seconds))
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def _limit_image_decodes() -> None:
    """Makes PIL refuse to open any image over the texture limit, in this child only.

    The checks read image sizes from their headers themselves
    (:mod:`placeit.engine.textures`); this is a second bound on whatever else might open
    an image here. The child is a throw-away process, so changing PIL's module setting
    affects nothing else.
    """
    import warnings

    from PIL import Image

    from placeit.engine.textures import MAX_TEXTURE_PIXELS

    Image.MAX_IMAGE_PIXELS = MAX_TEXTURE_PIXELS
    warnings.simplefilter("error", Image.DecompressionBombWarning)


def _child(request: dict[str, Any], out_fd: int) -> None:
    """Body of the forked child: never returns."""
    from placeit.api.mesh_check import inspect_and_validate

    try:
        _limit_resources(request["memory_bytes"], request["cpu_seconds"])
        _limit_image_decodes()
        data = Path(request["path"]).read_bytes()
        report = inspect_and_validate(
            data,
            request["format"],
            request["sha256"],
            float(request["scale"]),
            max_vertices=int(request["max_vertices"]),
            max_faces=int(request["max_faces"]),
        )
        result: dict[str, Any] = {"status": "ok", "report": report}
    except MeshRejected as exc:
        result = {
            "status": "rejected",
            "http_status": exc.status,
            "code": exc.code,
            "message": exc.message[:4000],
        }
    except MemoryError:
        result = {
            "status": "rejected",
            "http_status": 422,
            "code": "mesh_too_complex",
            "message": "parsing the mesh needed more memory than the server allows; "
            "simplify the mesh (fewer vertices and faces)",
        }
    except BaseException as exc:
        result = {
            "status": "rejected",
            "http_status": 422,
            "code": "invalid_mesh",
            "message": f"could not read the mesh: {type(exc).__name__}: {exc}"[:4000],
        }
    try:
        payload = json.dumps(result, allow_nan=False).encode()
    except ValueError:
        payload = json.dumps(
            {
                "status": "rejected",
                "http_status": 422,
                "code": "mesh_non_finite",
                "message": "the mesh report holds non-finite numbers",
            }
        ).encode()
    view = memoryview(payload)
    while view:
        written = os.write(out_fd, view)
        view = view[written:]
    os._exit(0)


def _run_one(request: dict[str, Any]) -> dict[str, Any]:
    """Forks a child for one request and collects its answer (in the server)."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        os.close(read_fd)
        try:
            _child(request, write_fd)
        finally:
            os._exit(70)
    os.close(write_fd)
    deadline = time.monotonic() + float(request["timeout_s"])
    chunks: list[bytes] = []
    size = 0
    timed_out = False
    try:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                timed_out = True
                break
            ready, _, _ = select.select([read_fd], [], [], remaining)
            if not ready:
                timed_out = True
                break
            chunk = os.read(read_fd, 1 << 16)
            if not chunk:
                break
            size += len(chunk)
            if size > MAX_RESULT_BYTES:
                timed_out = False
                chunks = []
                break
            chunks.append(chunk)
    finally:
        os.close(read_fd)
    if timed_out or size > MAX_RESULT_BYTES:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    if timed_out:
        return {"status": "timeout"}
    if chunks:
        try:
            answer: dict[str, Any] = json.loads(b"".join(chunks))
            return answer
        except ValueError:
            pass
    return {
        "status": "crashed",
        "signal": os.WTERMSIG(status) if os.WIFSIGNALED(status) else None,
        "exit_code": os.WEXITSTATUS(status) if os.WIFEXITED(status) else None,
    }


def serve(stdin: IO[bytes], stdout: IO[bytes]) -> None:
    """The server loop: one request line in, one answer line out, until EOF."""
    import placeit.api.mesh_check
    import placeit.engine.meshes
    import placeit.engine.textures  # noqa: F401 - imported once, inherited by every fork

    stdout.write(READY)
    stdout.flush()
    for line in stdin:
        try:
            request = json.loads(line)
            answer = _run_one(request)
        except Exception as exc:  # a bad request must not kill the server
            answer = {"status": "crashed", "signal": None, "error": str(exc)[:500]}
        stdout.write(json.dumps(answer).encode() + b"\n")
        stdout.flush()


# ------------------------------------------------------------------ the client


class _Server:
    """One sandbox server process, used by one request at a time."""

    def __init__(self, start_timeout_s: float) -> None:
        self._start_timeout = start_timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._buffer = b""

    def _start(self) -> subprocess.Popen[bytes]:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        proc = subprocess.Popen(
            [sys.executable, "-m", "placeit.api.mesh_sandbox"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            close_fds=True,
            start_new_session=True,
        )
        self._proc = proc
        self._buffer = b""
        line = self._read_line(self._start_timeout)
        if line != READY.strip():
            self.kill()
            raise RuntimeError("the mesh sandbox server did not start")
        return proc

    def _read_line(self, timeout: float) -> bytes | None:
        assert self._proc is not None and self._proc.stdout is not None
        fd = self._proc.stdout.fileno()
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], remaining)
            if not ready:
                return None
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return None
            self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line

    def request(self, payload: dict[str, Any], timeout: float) -> dict[str, Any] | None:
        proc = self._proc
        if proc is None or proc.poll() is not None:
            proc = self._start()
        assert proc.stdin is not None
        try:
            proc.stdin.write(json.dumps(payload).encode() + b"\n")
            proc.stdin.flush()
        except OSError:
            self.kill()
            return None
        line = self._read_line(timeout)
        if line is None:
            self.kill()
            return None
        answer: dict[str, Any] = json.loads(line)
        return answer

    def kill(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, signal.SIGKILL)
        with contextlib.suppress(Exception):
            proc.kill()
            proc.wait(5)


class MeshChecker:
    """Parses and validates uploads in the sandbox (see the module docstring).

    Args:
        timeout_s: Wall-clock limit of one parse; the child is killed after it.
        memory_mb: Address space a child may add to its start-up size (MiB).
        concurrency: Parses at once (one sandbox server each); others wait.
        start_timeout_s: How long a sandbox server may take to start.
    """

    def __init__(
        self,
        *,
        timeout_s: float,
        memory_mb: int,
        concurrency: int = 2,
        start_timeout_s: float = 60.0,
    ) -> None:
        self.timeout_s = float(timeout_s)
        self.memory_bytes = int(memory_mb) << 20
        self._idle: queue.LifoQueue[_Server] = queue.LifoQueue()
        for _ in range(concurrency):
            self._idle.put(_Server(start_timeout_s))
        self._all: list[_Server] = list(self._idle.queue)
        self._closed = threading.Event()

    def check(
        self,
        path: Path,
        fmt: str,
        sha256: str,
        *,
        scale: float,
        max_vertices: int,
        max_faces: int,
    ) -> dict[str, Any]:
        """Parses and validates the file at ``path`` (blocking; call from a thread).

        Returns:
            The mesh report.

        Raises:
            MeshRejected: The mesh is refused, took too long or too much memory.
            RuntimeError: The sandbox could not run (a server problem, not the file's).
        """
        if self._closed.is_set():
            raise RuntimeError("the mesh checker is closed")
        payload = {
            "path": str(path),
            "format": fmt,
            "sha256": sha256,
            "scale": float(scale),
            "max_vertices": int(max_vertices),
            "max_faces": int(max_faces),
            "memory_bytes": self.memory_bytes,
            "cpu_seconds": self.timeout_s,
            "timeout_s": self.timeout_s,
        }
        server = self._idle.get()
        try:
            answer = server.request(payload, self.timeout_s + 10.0)
        finally:
            self._idle.put(server)
        return self._interpret(answer, sha256, fmt)

    def _interpret(self, answer: dict[str, Any] | None, sha256: str, fmt: str) -> dict[str, Any]:
        if answer is None:
            raise RuntimeError("the mesh sandbox server did not answer; it was restarted")
        status = answer.get("status")
        if status == "ok":
            report: dict[str, Any] = answer["report"]
            return report
        if status == "rejected":
            raise MeshRejected(
                int(answer["http_status"]), str(answer["code"]), str(answer["message"])
            )
        if status == "timeout":
            logger.warning(
                "mesh parse timed out",
                extra={"action": "mesh_timeout", "sha256": sha256, "format": fmt},
            )
            raise MeshRejected(
                422,
                "mesh_parse_timeout",
                f"parsing the mesh took longer than {self.timeout_s:g} s; simplify it",
            )
        if answer.get("signal") is not None:
            raise MeshRejected(
                422,
                "mesh_too_complex",
                f"the mesh parser was stopped by signal {answer['signal']} (memory or CPU "
                "limit); simplify the mesh",
            )
        raise RuntimeError(f"the mesh sandbox failed: {answer}")

    def close(self) -> None:
        """Stops every sandbox server."""
        self._closed.set()
        for server in self._all:
            server.kill()


if __name__ == "__main__":
    serve(sys.stdin.buffer, sys.stdout.buffer)
