"""The services of one cell for `sgtm run` and `sgtm bench`: use those already running, or
start compose.yaml's entries in the background (logs to a file) and stop them afterwards."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from sgtm.launcher import Launcher, default_compose_file
from orchestrator.rollout import SERVICES
from services.bus import Bus, BusError

NEEDED = (*SERVICES, "orchestrator")


class StackError(RuntimeError):
    pass


def interrupt_on_sigterm() -> None:
    """Make SIGTERM (a `kill`, a job scheduler's stop) interrupt this process as Ctrl-C does,
    so that the services it started are stopped too rather than left running."""

    def raise_interrupt(_signum, _frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, raise_interrupt)


class Stack:
    """compose.yaml's services of one cell, started in a thread of this process."""

    def __init__(self, endpoint: str, cell: str, record: str, log_path: str | Path, compose: str | None = None,
                 with_router: bool = True, ready_timeout: float = 180.0):
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        self.log_path = Path(log_path)
        self.log = open(self.log_path, "a", buffering=1)
        env = {"SGTM_BUS": endpoint, "SGTM_CELL": cell, "SGTM_RECORD": os.path.abspath(record)}
        self.launcher = Launcher(compose or default_compose_file(), env, out=self.log, with_router=with_router)
        self.ready = threading.Event()
        self.code: int | None = None
        self.thread = threading.Thread(target=self._up, args=(ready_timeout,), daemon=True)

    def _up(self, ready_timeout: float) -> None:
        self.code = self.launcher.up(ready_timeout=ready_timeout, on_ready=self.ready.set)

    def start(self) -> "Stack":
        self.thread.start()
        while not self.ready.wait(0.5):
            if not self.thread.is_alive():
                tail = "".join(self.log_path.read_text().splitlines(True)[-15:])
                raise StackError(f"the services did not come up (log {self.log_path}):\n{tail}")
        return self

    def recorder_deaths(self) -> int:
        """How often the cell's recorder exited while it ran (each restart writes a new file)."""
        return sum(c.restarts + (c.proc is not None and c.proc.poll() is not None)
                   for c in self.launcher.children if c.entry.name == "recorder")

    def stop(self) -> None:
        self.launcher.stopping.set()
        self.thread.join(120)
        self.log.close()


def running(endpoint: str, cell: str) -> tuple[bool, set[str]]:
    """(is a router reachable, which services of the cell are alive)."""
    try:
        with Bus(endpoint, cell=cell, name="probe", connect_timeout=1.0) as bus:
            return True, bus.alive(timeout=1.0)
    except BusError:
        return False, set()


def start_recorder(endpoint: str, cell: str, record: str) -> subprocess.Popen:
    """A recorder of one cell's keys, beside services someone else started."""
    from schemas import keys

    return subprocess.Popen([sys.executable, "-m", "sgtm", "record", "--out", record, "--keys",
                             keys.cell_prefix(cell)], env=os.environ | {"SGTM_BUS": endpoint, "SGTM_CELL": cell},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def drain(stream) -> None:
    """Read a child's pipe to its end in a thread, so that its writes never block on a full pipe."""
    def read_all() -> None:
        for _ in iter(stream.readline, b""):
            pass

    threading.Thread(target=read_all, daemon=True).start()
