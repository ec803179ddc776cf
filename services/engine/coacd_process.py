"""CoACD in a child process, so that a convex decomposition has a time limit.

CoACD is native code that cannot be interrupted from Python: on a bad mesh (a
10-triangle open surface took 106 s and gave 13 parts) a job would wait for it with no
way out. :func:`run_coacd_limited` runs it as ``python -m placeit.engine.coacd_process``,
sending the mesh and the parameters as an ``.npz`` on stdin and reading the parts back
as an ``.npz`` on stdout; past ``timeout_s`` the child is killed and
:class:`DecompositionTimeoutError` says what to do instead.
"""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np

from placeit.engine.meshes import DecompositionTimeoutError, MeshError

__all__ = ["run_coacd_limited"]

#: The child's stderr kept in an error message, characters.
_STDERR_TAIL = 2000


def _npz(**arrays: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def run_coacd_limited(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    threshold: float,
    max_hulls: int,
    seed: int,
    timeout_s: float,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Run CoACD on a mesh in a child process, killed after ``timeout_s``.

    Args:
        vertices: (V, 3) float vertices, any units.
        faces: (F, 3) int triangles.
        threshold: CoACD concavity threshold.
        max_hulls: upper bound on the number of parts.
        seed: CoACD's seed.
        timeout_s: wall-clock limit of the decomposition, s (> 0).

    Returns:
        The parts as ``(vertices (n, 3), faces (m, 3))`` pairs, as ``coacd.run_coacd``.

    Raises:
        ValueError: ``timeout_s`` is not positive.
        DecompositionTimeoutError: the decomposition did not finish in ``timeout_s``.
        MeshError: CoACD failed (its message is included).
    """
    if not timeout_s > 0:
        raise ValueError(f"the decomposition time limit must be positive, got {timeout_s!r} s")
    request = _npz(
        vertices=np.asarray(vertices, dtype=np.float64),
        faces=np.asarray(faces, dtype=np.int64),
        params=np.array([threshold, max_hulls, seed], dtype=np.float64),
    )
    try:
        done = subprocess.run(
            [sys.executable, "-m", "placeit.engine.coacd_process"],
            input=request,
            capture_output=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        raise DecompositionTimeoutError(
            f"the convex decomposition (CoACD) of this mesh ({len(faces)} faces) did not "
            f"finish in {timeout_s:g} s and was stopped. A mesh that is not watertight is "
            "the usual cause: repair it (`placeit mesh repair FILE`, or `repair: true` on "
            "its mesh in the scenario), give its convex parts as `hulls:`, or allow more "
            "time with PLACEIT_DECOMPOSITION_TIMEOUT_S (seconds)"
        ) from None
    if done.returncode != 0:
        tail = done.stderr.decode(errors="replace")[-_STDERR_TAIL:]
        raise MeshError(f"the convex decomposition (CoACD) failed: {tail.strip()}")
    with np.load(io.BytesIO(done.stdout)) as data:
        count = int(data["count"])
        return [(data[f"v{i}"], data[f"f{i}"]) for i in range(count)]


def _main() -> None:
    """The child: an ``.npz`` request on stdin, the parts as an ``.npz`` on stdout."""
    import coacd

    with np.load(io.BytesIO(sys.stdin.buffer.read())) as request:
        vertices, faces = request["vertices"], request["faces"]
        threshold, max_hulls, seed = request["params"].tolist()
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(vertices, faces),
        threshold=float(threshold),
        max_convex_hull=int(max_hulls),
        seed=int(seed),
    )
    out: dict[str, np.ndarray] = {"count": np.array(len(parts))}
    for i, (v, f) in enumerate(parts):
        out[f"v{i}"] = np.asarray(v, dtype=np.float64)
        out[f"f{i}"] = np.asarray(f, dtype=np.int64)
    sys.stdout.buffer.write(_npz(**out))
    sys.stdout.buffer.flush()


if __name__ == "__main__":
    _main()
