"""``placeit serve``: the REST API, one worker and a local Ray — one command.

:func:`main` migrates the catalogue (SQLite in the data folder unless
``PLACEIT_DATABASE_URL`` says otherwise), starts one worker daemon as a child process
(``python -m placeit.cli worker``: it claims jobs from the catalogue queue and runs
them; with the ``ray`` executor it starts an embedded local Ray without a dashboard),
then serves the API with uvicorn in this process.

Priorities. The API answers people; the search is batch work. So the worker runs at
nice 10 and everything it starts inherits that (Ray's raylet and GCS run at 10; its
evaluation processes add ``RAY_worker_niceness``, 15, so they run at 19). The worker
stays in serve's session (so in the same scheduler autogroup: niceness only orders
processes within one) but gets its own process group. serve also freezes its start-up
heap out of the garbage collector (:func:`freeze_heap`): a full collection of it
stalled every request for 120–150 ms about once a minute under status polls.

Shutdown. The first SIGTERM or SIGINT (to serve's PID, or to its process group, e.g.
Ctrl-C) stops accepting connections, ends every open event stream with a final
``event: shutdown`` (data ``{"id", "reconnect": true, "reason"}``: the client should
reconnect, to this server once it is back or to another), cuts any other response
still running after ``shutdown_grace_s`` seconds, and sends the worker one SIGTERM
(it checkpoints and hands its job back to the queue); the worker is never restarted
from then on, and serve waits for it (at most ``worker_stop_grace_s``, then SIGKILL).
Because the worker has its own process group, a signal to serve's group reaches the
worker only through serve — once. A second SIGTERM or SIGINT exits at once (without
waiting for the worker, which finishes stopping on its own and dies with serve anyway).
While the API runs, a worker that dies is restarted after a few seconds; it dies with
serve (``PR_SET_PDEATHSIG``).

The API listens on 127.0.0.1 by default; give ``host="0.0.0.0"`` to expose it on a
lab network. The Ray dashboard is never started or proxied. Per-request access logs
are off by default (``access_log=True`` turns them on): at hundreds of status polls per
second they cost the API about 8 % more CPU per request (more on a terminal).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from placeit.workers.signals import set_parent_death_signal

logger = logging.getLogger(__name__)

WORKER_STOP_GRACE_S = 60.0
WORKER_RESTART_DELAY_S = 5.0
SHUTDOWN_GRACE_S = 5.0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_FORCED = 1


def _child_setup(nice: int) -> None:  # pragma: no cover - runs in the child before exec
    """In the worker before exec: die with serve, own process group, lower priority."""
    set_parent_death_signal(signal.SIGTERM)
    # Its own process group (same session, hence same autogroup): a signal sent to
    # serve's group (Ctrl-C, `kill -TERM -<pgid>`) reaches the worker only via serve.
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)


def worker_command(
    *,
    data_dir: Path,
    database_url: str,
    executor: str,
    processes: int,
    lease_seconds: float,
    ray_address: str | None,
) -> list[str]:
    """The command line of the worker daemon ``placeit serve`` starts."""
    cmd = [
        sys.executable,
        "-m",
        "placeit.cli",
        "worker",
        "--data-dir",
        str(data_dir),
        "--database-url",
        database_url,
        "--executor",
        executor,
        "--processes",
        str(processes),
        "--lease",
        str(lease_seconds),
        "--poll-interval",
        "1.0",
    ]
    if ray_address:
        cmd += ["--ray-address", ray_address]
    return cmd


class WorkerSupervisor:
    """Runs the worker daemon as a child process and restarts it if it dies.

    Once :meth:`begin_stop` was called the worker gets one SIGTERM and is never
    restarted again, whatever happens to it.

    Args:
        command: The worker's command line.
        env: Its environment.
        nice: Niceness added to the worker, so that the API (which answers people)
            outranks the search (which is batch work) on a shared machine.
    """

    def __init__(self, command: Sequence[str], env: dict[str, str], nice: int = 10) -> None:
        self._command = list(command)
        self._env = env
        self._nice = nice
        self._proc: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._abandoned = False
        self._spawns = 0
        self._thread = threading.Thread(target=self._watch, name="worker-supervisor", daemon=True)

    @property
    def pid(self) -> int | None:
        """The current worker's PID."""
        return None if self._proc is None else self._proc.pid

    @property
    def spawns(self) -> int:
        """How many worker processes were started."""
        return self._spawns

    def _spawn(self) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            self._command,
            env=self._env,
            stdin=subprocess.DEVNULL,
            preexec_fn=functools.partial(_child_setup, self._nice),  # noqa: PLW1509 - prctl, nice
        )
        self._spawns += 1
        logger.info("worker started", extra={"action": "worker_spawn", "pid": proc.pid})
        return proc

    def start(self) -> WorkerSupervisor:
        """Starts the worker and the watchdog thread."""
        self._proc = self._spawn()
        self._thread.start()
        return self

    def _watch(self) -> None:
        while not self._stopping.wait(1.0):
            proc = self._proc
            if proc is None or proc.poll() is None:
                continue
            logger.warning(
                "worker exited; restarting it",
                extra={"action": "worker_exit", "code": proc.returncode},
            )
            if self._stopping.wait(WORKER_RESTART_DELAY_S):
                return
            with self._lock:
                if self._stopping.is_set():
                    return
                self._proc = self._spawn()

    def begin_stop(self) -> None:
        """Stops restarting the worker and sends it one SIGTERM (checkpoint, requeue)."""
        with self._lock:
            if self._stopping.is_set():
                return
            self._stopping.set()
            proc = self._proc
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            logger.info("worker asked to stop", extra={"action": "worker_stop", "pid": proc.pid})

    def abandon(self) -> None:
        """Makes :meth:`wait` return at once (a second signal: exit now). Signal-safe."""
        self._abandoned = True

    def wait(self, grace_s: float = WORKER_STOP_GRACE_S) -> int | None:
        """Waits for the stopping worker; SIGKILLs its process group after ``grace_s``.

        Returns:
            Its exit code, or ``None`` if :meth:`abandon` was called first.
        """
        proc = self._proc
        if proc is None:
            return 0
        deadline = time.monotonic() + grace_s
        while proc.poll() is None:
            if self._abandoned:
                return None
            if time.monotonic() > deadline:
                logger.warning(
                    "worker did not stop in time; killing it",
                    extra={"action": "worker_kill", "pid": proc.pid, "grace_s": grace_s},
                )
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(proc.pid, signal.SIGKILL)
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(10)
                break
            time.sleep(0.05)
        return proc.returncode

    def stop(self, grace_s: float = WORKER_STOP_GRACE_S) -> None:
        """SIGTERM (graceful: checkpoint and requeue), then SIGKILL after ``grace_s``."""
        self.begin_stop()
        self.wait(grace_s)


def freeze_heap() -> None:
    """Moves every object alive now (modules, the app, its routes) out of the GC's reach.

    A full collection of the API's start-up heap (~170 000 objects: FastAPI, pydantic,
    SQLAlchemy, NumPy, SciPy…) stalls every request for tens to hundreds of ms, and
    under status polls one comes every ~15 s; frozen, later full collections only scan
    what was allocated since (``gc.freeze``). It also makes the final collection at
    exit short.
    """
    gc.collect()
    gc.freeze()


def _make_server(config: Any, on_stop: Callable[[], None], on_force: Callable[[], None]) -> Any:
    """A uvicorn server whose signals end open streams and stop the worker at once."""
    import uvicorn

    class ServeServer(uvicorn.Server):
        """uvicorn's server; the first signal also runs ``on_stop``, a second forces."""

        forced = False
        _loop: asyncio.AbstractEventLoop | None = None

        async def serve(self, sockets: Any = None) -> None:
            self._loop = asyncio.get_running_loop()
            await super().serve(sockets)

        @contextlib.contextmanager
        def capture_signals(self) -> Generator[None, None, None]:
            # Like uvicorn's, without re-raising the signal afterwards: serve still has
            # a worker to stop, and decides its own exit code.
            if threading.current_thread() is not threading.main_thread():
                yield
                return
            previous = {sig: signal.signal(sig, self.handle_exit) for sig in STOP_SIGNALS}
            try:
                yield
            finally:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)

        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            if self.should_exit:  # a second SIGTERM or SIGINT: exit now
                self.force_exit = True
                self.forced = True
                on_force()
                return
            self.should_exit = True
            if self._loop is not None and not self._loop.is_closed():
                self._loop.call_soon_threadsafe(on_stop)

    return ServeServer(config)


def main(
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    data_dir: Path | str | None = None,
    database_url: str | None = None,
    executor: str = "auto",
    processes: int = 0,
    ray_address: str | None = None,
    worker: bool = True,
    lease_seconds: float = 30.0,
    worker_nice: int = 10,
    log_level: str = "info",
    access_log: bool = False,
    shutdown_grace_s: float = SHUTDOWN_GRACE_S,
    worker_stop_grace_s: float = WORKER_STOP_GRACE_S,
) -> int:
    """Serves the API with one worker until interrupted.

    Args:
        host: Interface to listen on.
        port: TCP port.
        data_dir: Data folder (default ``PLACEIT_DATA_DIR`` or ``./placeit-data``).
        database_url: Catalogue (default ``PLACEIT_DATABASE_URL`` or SQLite there).
        executor: The worker's executor (``auto``: Ray when installed, else local).
        processes: Local executor: evaluation processes (0: all cores).
        ray_address: Ray cluster (default ``RAY_ADDRESS``, else a local Ray).
        worker: Start the worker (False: API only; run ``placeit worker`` elsewhere).
        lease_seconds: The worker's job lease (heartbeats, hence progress updates, come
            every third of it).
        worker_nice: Niceness of the worker process (0 keeps its priority).
        log_level: uvicorn's log level.
        access_log: Log every request (uvicorn's access log).
        shutdown_grace_s: After the first signal, responses still running this long
            (downloads; event streams end at once) are cut.
        worker_stop_grace_s: How long the stopping worker may take before SIGKILL.

    Returns:
        The exit code: 0 after a clean shutdown, 1 if the server did not start or a
        second signal forced the exit.
    """
    import uvicorn

    from placeit.api.main import create_app
    from placeit.api.settings import Settings
    from placeit.catalog import make_engine, upgrade
    from placeit.config import data_dir_from_env, database_url_from_env

    root = data_dir_from_env(Path(data_dir) if data_dir is not None else None).absolute()
    url = database_url_from_env(root, database_url)
    ray = ray_address or os.environ.get("RAY_ADDRESS") or None
    root.mkdir(parents=True, exist_ok=True)
    engine = make_engine(url)
    try:
        upgrade(engine)
    finally:
        engine.dispose()
    settings = Settings(data_dir=root, database_url=url, ray_address=ray)
    app = create_app(settings)
    supervisor: WorkerSupervisor | None = None
    if worker:
        env = {**os.environ, "PLACEIT_DATA_DIR": str(root), "PLACEIT_DATABASE_URL": url}
        supervisor = WorkerSupervisor(
            worker_command(
                data_dir=root,
                database_url=url,
                executor=executor,
                processes=processes,
                lease_seconds=lease_seconds,
                ray_address=ray,
            ),
            env,
            nice=worker_nice,
        ).start()

    def on_stop() -> None:
        logger.info("serve stopping", extra={"action": "serve_stop"})
        app.state.placeit.begin_shutdown()
        if supervisor is not None:
            supervisor.begin_stop()

    def on_force() -> None:
        if supervisor is not None:
            supervisor.abandon()

    server = _make_server(
        uvicorn.Config(
            app,
            host=host,
            port=port,
            log_level=log_level,
            access_log=access_log,
            proxy_headers=False,
            server_header=False,
            timeout_graceful_shutdown=shutdown_grace_s,
        ),
        on_stop,
        on_force,
    )
    started = time.monotonic()
    worker_code: int | None = 0
    freeze_heap()
    try:
        server.run()
    finally:
        # Signals from now on can only be a second one: exit without waiting.
        with contextlib.suppress(ValueError):  # not the main thread: keep the defaults
            for sig in STOP_SIGNALS:
                signal.signal(sig, lambda s, f: on_force())
        if supervisor is not None:
            supervisor.begin_stop()
            worker_code = None if server.forced else supervisor.wait(worker_stop_grace_s)
    logger.info(
        "serve stopped",
        extra={
            "action": "serve_exit",
            "seconds": round(time.monotonic() - started, 1),
            "forced": bool(server.forced or worker_code is None),
            "worker_exit_code": worker_code,
        },
    )
    if not server.started or server.forced or worker_code is None:
        return EXIT_FORCED
    return 0
