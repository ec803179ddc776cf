"""The machine a benchmark runs on: its description, a process tree and its CPU time.

Read from ``lscpu`` and ``/proc`` (Linux). Imported by the benchmarks as a sibling
module: ``api_load.py`` (per-process CPU of ``placeit serve``'s tree), ``throughput.py``
(CPU seconds of a job's stages), ``scaling.py`` and ``ray_ceiling.py`` (the machine,
Ray's processes).
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

__all__ = ["machine", "process_tree", "tree_cpu_seconds"]


def machine(**extra: object) -> dict[str, object]:
    """CPU model (``lscpu``), cores and Python version, plus ``extra`` (e.g. ``ray=…``)."""
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    model = next(
        (ln.split(":", 1)[1].strip() for ln in lscpu.splitlines() if "Model name" in ln), ""
    )
    return {
        "nproc": os.cpu_count(),
        "cpu": model or platform.processor(),
        "python": platform.python_version(),
        **extra,
    }


def _proc_children() -> dict[int, list[int]]:
    """``ppid → [pid]`` of every process on the machine (from ``/proc``)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry.name))
    return children


def process_tree(root: int) -> list[int]:
    """``root`` and all its descendants."""
    children = _proc_children()
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, []))
    return out


def tree_cpu_seconds(root: int | None = None) -> float:
    """CPU seconds (user + system) used so far by ``root``'s tree (default: this process).

    The sum, over ``root`` and its live descendants, of each one's own time plus that
    of its children it has already waited for (``/proc/<pid>/stat`` utime, stime,
    cutime, cstime), so a worker process that ended between two readings is not lost
    once its parent reaped it. A process that ends between the listing and its reading
    is skipped (its time then shows in its parent's ``cutime`` at the next reading).
    """
    hz = os.sysconf("SC_CLK_TCK")
    ticks = 0
    for pid in process_tree(os.getpid() if root is None else root):
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        ticks += sum(int(fields[k]) for k in (11, 12, 13, 14))
    return ticks / hz
