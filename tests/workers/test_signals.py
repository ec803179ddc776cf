"""signal_handlers_kept: a program's SIGTERM/SIGINT handlers survive code that replaces them."""

from __future__ import annotations

import signal
from collections.abc import Iterator

import pytest

from placeit.workers.signals import signal_handlers_kept


def _ours(signum: int, frame: object) -> None:
    """A program's handler."""


def _theirs(signum: int, frame: object) -> None:
    """What a library (ray.init) installs."""


@pytest.fixture
def restore_sigterm() -> Iterator[None]:
    before = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, before)


@pytest.mark.usefixtures("restore_sigterm")
def test_a_python_handler_is_put_back() -> None:
    signal.signal(signal.SIGTERM, _ours)
    with signal_handlers_kept():
        signal.signal(signal.SIGTERM, _theirs)
    assert signal.getsignal(signal.SIGTERM) is _ours


@pytest.mark.usefixtures("restore_sigterm")
def test_the_default_action_is_not_put_back() -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with signal_handlers_kept():
        signal.signal(signal.SIGTERM, _theirs)
    assert signal.getsignal(signal.SIGTERM) is _theirs
