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
import threading
from pathlib import Path

__all__ = ["TreeCpuMeter", "machine", "process_tree", "tree_cpu_seconds"]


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


def _own_cpu_ticks(pid: int) -> int | None:
    """utime + stime of one process (not its children), clock ticks; None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])


class TreeCpuMeter:
    """CPU seconds of a process tree whose processes come and go (Ray's workers).

    :func:`tree_cpu_seconds` reads a tree at two instants; a process that ended between
    them, and that no process of the tree waited for, is lost (Ray's workers are reaped
    outside the tree). This meter polls the tree every ``interval`` seconds from a
    thread and keeps each process's own CPU time (utime + stime, never its children's,
    so nothing is counted twice) as last seen: a process loses at most its last
    ``interval`` of CPU, and one that lived less than ``interval`` may be missed.

    Use as a context manager; :attr:`seconds` is the CPU used by the tree's processes
    since ``__enter__`` (what they had used before is not counted).
    """

    def __init__(self, root: int | None = None, interval: float = 0.25) -> None:
        self.root = os.getpid() if root is None else root
        self.interval = interval
        self._start: dict[int, int] = {}
        self._last: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, name="tree-cpu-meter", daemon=True)
        self._baseline_taken = False

    def _sample(self) -> None:
        for pid in process_tree(self.root):
            ticks = _own_cpu_ticks(pid)
            if ticks is None:
                continue
            # Alive at the start: its CPU so far is the baseline; born later: all of it.
            self._start.setdefault(pid, 0 if self._baseline_taken else ticks)
            self._last[pid] = max(ticks, self._last.get(pid, 0))
        self._baseline_taken = True

    def _poll(self) -> None:
        while not self._stop.wait(self.interval):
            self._sample()

    def __enter__(self) -> TreeCpuMeter:
        self._sample()  # what the processes alive now had used is the baseline
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._sample()

    @property
    def seconds(self) -> float:
        """CPU seconds used by the tree since the meter started."""
        hz = os.sysconf("SC_CLK_TCK")
        return sum(self._last[p] - self._start.get(p, 0) for p in self._last) / hz
