"""The files of a dataset's report, listed by the server and served by name.

The report stage writes ``report/`` inside the dataset folder (``report.html``,
``report.json``, ``figures/*.png``, ``heatmap.{parquet,ply,glb}``). The dashboard serves
those files — and nothing else. A request names a file by the key of
:func:`list_report`, which is built by listing the folder on the server: the client's
string is only ever looked up in that table, never joined to a path, so ``..``,
absolute paths, symlinks and files outside the dataset's own ``report/`` folder are a
404. Entries must be regular files (not symlinks) whose resolved path is inside that
dataset's ``report/`` folder, and they are opened without following symlinks.

``report.html`` and ``report.json`` are sent with the server's data folder replaced by
``<data-dir>`` (as the API scrubs dataset metadata), and ``report.html`` — which carries
its own inline scripts (the 3-D heatmap view) — under a sandboxing
``Content-Security-Policy``: it runs in an opaque origin, loads nothing from the network
and cannot reach the dashboard's cookie or routes.
"""

from __future__ import annotations

import json
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from placeit.schemas.layout import REPORT_FOLDER, REPORT_HTML, REPORT_JSON

FIGURES_FOLDER = "figures"

TOP_FILES: dict[str, str] = {
    REPORT_HTML: "text/html; charset=utf-8",
    REPORT_JSON: "application/json",
    "heatmap.parquet": "application/vnd.apache.parquet",
    "heatmap.ply": "application/octet-stream",
    "heatmap.glb": "model/gltf-binary",
}
"""The files of ``report/`` that are served, with their media types."""

FIGURE_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,100}\.png$")
"""Names of the figures served from ``report/figures/``."""

MAX_INLINE_BYTES = 64 << 20
"""Largest report file read into memory (``report.html``/``.json``, figures)."""

REPORT_CSP = (
    "sandbox allow-scripts; default-src 'none'; img-src data: blob:; "
    "style-src 'unsafe-inline'; script-src 'unsafe-inline'; frame-ancestors 'self'"
)
"""The policy ``report.html`` is served under (inline scripts, no network, own origin)."""


@dataclass(frozen=True, slots=True)
class ReportFile:
    """One servable file of a report.

    Attributes:
        name: Its name in the report (``report.html``, ``figures/coverage.png``…).
        path: Where it is (inside the dataset's ``report/`` folder).
        media_type: Its ``Content-Type``.
        bytes: Its size when listed.
    """

    name: str
    path: Path
    media_type: str
    bytes: int


class ReportFileMissingError(OSError):
    """A listed report file is no longer a regular file inside its folder."""


def report_folder(dataset_path: str | Path) -> Path:
    """The report folder of a dataset folder."""
    return Path(dataset_path) / REPORT_FOLDER


def _regular(entry: Path, folder: Path) -> os.stat_result | None:
    """``lstat`` of ``entry`` if it is a regular file (not a link) inside ``folder``."""
    try:
        st = entry.lstat()
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    try:
        inside = entry.resolve(strict=True).is_relative_to(folder.resolve(strict=True))
    except OSError:
        return None
    return st if inside else None


def list_report(dataset_path: str | Path) -> dict[str, ReportFile]:
    """The servable files of a dataset's report, by name (empty without a report).

    Args:
        dataset_path: The dataset's folder (from the catalogue, never the client).

    Returns:
        ``name → file`` for the :data:`TOP_FILES` present and the PNG figures of
        ``report/figures/`` matching :data:`FIGURE_PATTERN`, sorted by name.
    """
    folder = report_folder(dataset_path)
    if folder.is_symlink() or not folder.is_dir():
        return {}
    found: dict[str, ReportFile] = {}
    for name, media_type in TOP_FILES.items():
        path = folder / name
        st = _regular(path, folder)
        if st is not None:
            found[name] = ReportFile(name, path, media_type, st.st_size)
    figures = folder / FIGURES_FOLDER
    if figures.is_dir() and not figures.is_symlink():
        with os.scandir(figures) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                if not FIGURE_PATTERN.match(entry.name):
                    continue
                path = figures / entry.name
                st = _regular(path, folder)
                if st is not None:
                    name = f"{FIGURES_FOLDER}/{entry.name}"
                    found[name] = ReportFile(name, path, "image/png", st.st_size)
    return found


def open_report_file(file: ReportFile) -> tuple[BinaryIO, os.stat_result]:
    """Opens a listed report file without following a symlink put there since.

    Returns:
        The open binary file and its ``fstat``.

    Raises:
        ReportFileMissingError: It is missing or no longer a regular file.
    """
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(file.path, flags | os.O_NONBLOCK)
    except OSError as exc:
        raise ReportFileMissingError(f"{file.name} is gone: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ReportFileMissingError(f"{file.name} is not a regular file")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb"), st
    except BaseException:
        os.close(fd)
        raise


def read_report_file(file: ReportFile) -> bytes:
    """The bytes of a (small) listed report file.

    Raises:
        ReportFileMissingError: It is missing, not a regular file, or too large to inline.
    """
    handle, st = open_report_file(file)
    with handle:
        if st.st_size > MAX_INLINE_BYTES:
            raise ReportFileMissingError(f"{file.name} is larger than {MAX_INLINE_BYTES} bytes")
        return handle.read(MAX_INLINE_BYTES + 1)


JSON_PLACEHOLDER = "<data-dir>"
"""What replaces the data folder in ``report.json`` (as the API's ``scrub_paths``)."""
HTML_PLACEHOLDER = "&lt;data-dir&gt;"
"""The same in ``report.html``, whose paths are HTML text."""


def scrub_text(text: str, roots: tuple[str, ...], placeholder: str = JSON_PLACEHOLDER) -> str:
    """``text`` with every server folder in ``roots`` replaced by ``placeholder``."""
    for root in sorted({r for r in roots if r}, key=len, reverse=True):
        text = text.replace(root, placeholder)
    return text


def read_report_numbers(file: ReportFile, roots: tuple[str, ...]) -> dict[str, Any]:
    """``report.json`` as a dict, server folders scrubbed (``{}`` if unreadable).

    Raises:
        ReportFileMissingError: It is missing or not a regular file.
    """
    raw = read_report_file(file).decode("utf-8", errors="replace")
    try:
        numbers = json.loads(scrub_text(raw, roots))
    except ValueError:
        return {}
    return numbers if isinstance(numbers, dict) else {}
