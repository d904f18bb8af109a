"""`sgtm up` as a test runs it: its own process, its output collected line by line, the pid of
each service it started read off that output."""

from __future__ import annotations

import re
import signal
import threading

from tests.conftest import PY, spawn, wait_until


class Up:
    """`sgtm up` in its own process, its output collected line by line."""

    def __init__(self, endpoint: str, record: str, cell: str = "rec", compose: str | None = None,
                 env: dict | None = None):
        args = [PY, "-m", "sgtm", "up", "--bus", endpoint, "--cell", cell, "--record", record]
        if compose:
            args += ["--compose", compose]
        self.p = spawn(args, env=env)
        self.lines: list[str] = []
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self) -> None:
        for raw in iter(self.p.stdout.readline, b""):
            self.lines.append(raw.decode(errors="replace").rstrip("\n"))

    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_ready(self, timeout: float = 60.0) -> None:
        wait_until(lambda: "services alive" in self.text() or self.p.poll() is not None, timeout, what="sgtm up ready")
        assert "services alive" in self.text(), self.text()

    def pids(self) -> dict[str, int]:
        return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\S+)\s+\| started \(pid (\d+)\)", self.text(), re.M)}

    def stop(self, sig: int = signal.SIGTERM) -> int:
        self.p.send_signal(sig)
        rc = self.p.wait(30)
        self.t.join(5)
        return rc
