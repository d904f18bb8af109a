"""`sgtm up`: starts every entry of compose.yaml as its own process, prefixes its log lines with
its name, waits for liveliness, restarts per policy, and stops them all on Ctrl-C or SIGTERM.

Children are started with subprocess (fork+exec, never a bare fork of a process that holds a
Zenoh session), each in its own process group so that stopping it stops all it started.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from sgtm.compose import DEFAULT_PROFILES, ComposeError, Entry, compose_env, load, select, start_order

COLORS = ["36", "33", "35", "32", "34", "31", "96", "93", "95", "92"]
# the top-level compose.yaml, shipped in the package (tests/sgtm/test_compose.py fails when it differs)
PACKAGED_COMPOSE = Path(__file__).resolve().parent / "data" / "compose.yaml"


def default_compose_file() -> Path:
    """`./compose.yaml`, else the one shipped in the package (`--compose FILE` comes first)."""
    here = Path.cwd() / "compose.yaml"
    return here if here.is_file() else PACKAGED_COMPOSE


def project_dir(compose_file: str | Path) -> Path:
    """Where the services run and `.env` is read: beside the compose file, as docker compose has
    it; for the packaged copy (inside the installed package) the current directory."""
    compose_file = Path(compose_file).resolve()
    return Path.cwd() if compose_file == PACKAGED_COMPOSE else compose_file.parent


def resolve_command(cmd: list[str]) -> list[str]:
    """`sgtm ...` and `python ...` run with this interpreter, so the launcher's environment
    (its virtual environment) is the services' too."""
    head, rest = cmd[0], cmd[1:]
    if head == "sgtm":
        return [sys.executable, "-m", "sgtm", *rest]
    if head in ("python", "python3"):
        return [sys.executable, *rest]
    return cmd


@dataclass
class Child:
    entry: Entry
    color: str
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    gave_up: bool = False
    tail: list[str] = field(default_factory=list)


class _Stopping(Exception):
    """A stop came while a service was still coming up."""


class Launcher:
    def __init__(self, compose_file: str | Path, env: dict[str, str], out: IO[str] = sys.stdout,
                 cwd: str | Path | None = None, with_router: bool = True, profiles=None):
        self.compose_file = Path(compose_file)
        self.env = env
        project = Path(cwd) if cwd else project_dir(self.compose_file)
        entries = select(load(self.compose_file, compose_env(project, env)), profiles)
        self.profiles = list(profiles or DEFAULT_PROFILES)
        # without the router: another stack's router (or the benchmark's) carries this cell
        self.entries = [e for e in start_order(entries) if with_router or not e.is_router]
        width = max(len(e.name) for e in self.entries)
        self.width = width
        self.children = [Child(e, COLORS[i % len(COLORS)]) for i, e in enumerate(self.entries)]
        self.out = out
        self.cwd = str(project)
        # re-entrant: the Ctrl-C handler says so on the main thread, perhaps while it is saying a line
        self._out_lock = threading.RLock()
        self.stopping = threading.Event()
        self._color = hasattr(out, "isatty") and out.isatty()

    # --- output -----------------------------------------------------------------------------

    def say(self, name: str, line: str, color: str = "1") -> None:
        prefix = f"{name:<{self.width}} |"
        if self._color:
            prefix = f"\x1b[{color}m{prefix}\x1b[0m"
        with self._out_lock:
            self.out.write(f"{prefix} {line}\n")
            self.out.flush()

    def _pump(self, child: Child, stream: IO[bytes]) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode(errors="replace").rstrip("\n")
            child.tail = (child.tail + [line])[-20:]
            self.say(child.entry.name, line, child.color)
        stream.close()

    # --- processes --------------------------------------------------------------------------

    def _start(self, child: Child) -> None:
        env = os.environ | self.env | child.entry.environment | {"PYTHONUNBUFFERED": "1"}
        cmd = resolve_command(child.entry.command)
        child.proc = subprocess.Popen(
            cmd, env=env, cwd=self.cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, start_new_session=True,
        )
        self.say(child.entry.name, f"started (pid {child.proc.pid}): {' '.join(child.entry.command)}", child.color)
        threading.Thread(target=self._pump, args=(child, child.proc.stdout), daemon=True).start()

    def _stop(self, child: Child, timeout: float = 10.0) -> None:
        p = child.proc
        if p is None or p.poll() is not None:
            return
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.say(child.entry.name, f"did not stop within {timeout:g} s; killing", child.color)
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
        # anything it left in its group goes too
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.say(child.entry.name, f"stopped (exit code {p.returncode})", child.color)

    def _wait_alive(self, child: Child, bus, timeout: float) -> None:
        """Block until the child's liveliness shows (the router: until a session connects)."""
        from services.bus import Bus, BusError, MissingServices

        deadline = time.monotonic() + timeout
        while True:
            if self.stopping.is_set():  # Ctrl-C or SIGTERM while it starts: stop now, not once it is up
                raise _Stopping()
            if child.proc.poll() is not None:
                tail = "\n".join(child.tail[-10:])
                raise RuntimeError(f"{child.entry.name} exited with code {child.proc.returncode} while starting:\n{tail}")
            left = deadline - time.monotonic()
            try:
                if bus is None:  # the router answers once a session can connect to it
                    bus = Bus(self.env.get("SGTM_BUS"), cell=self.env.get("SGTM_CELL"), name="launcher", tls=self.env.get("SGTM_TLS"),
                              connect_timeout=min(0.5, max(left, 0)))
                if not child.entry.is_router:
                    bus.wait_for([child.entry.liveliness], timeout=min(0.5, max(left, 0)))
                return bus
            except (BusError, MissingServices) as e:
                if time.monotonic() >= deadline:
                    raise RuntimeError(f"{child.entry.name} did not come up within {timeout:g} s: {e}") from None

    def _should_restart(self, child: Child, code: int) -> bool:
        e = child.entry
        if e.restart in ("always", "unless-stopped"):
            return True
        if e.restart == "on-failure" and code != 0:
            return e.max_restarts is None or child.restarts < e.max_restarts
        return False

    # --- the whole life ---------------------------------------------------------------------

    def up(self, ready_timeout: float = 60.0, on_ready=None) -> int:
        """Start everything, supervise until stopped; returns the exit code for `sgtm up`."""
        bus = None
        try:
            for child in self.children:
                if self.stopping.is_set():
                    return 130
                self._start(child)
                bus = self._wait_alive(child, bus, ready_timeout)
                self.say(child.entry.name, "alive", child.color)
            self.say("sgtm up", f"{len(self.children)} services alive: {', '.join(c.entry.name for c in self.children)}")
            if on_ready:
                on_ready()
            self._supervise()
            return 0
        except _Stopping:
            return 130
        except RuntimeError as e:
            self.say("sgtm up", f"error: {e}")
            return 1
        finally:
            if bus is not None:
                bus.close()
            self.down()

    def _supervise(self) -> None:
        while not self.stopping.wait(0.2):
            for child in self.children:
                p = child.proc
                if p is None or p.poll() is None or child.gave_up:
                    continue
                if child.next_start == 0.0:
                    code = p.returncode
                    if not self._should_restart(child, code):
                        self.say(child.entry.name, f"exited with code {code}; restart policy {child.entry.restart!r}: not restarting", child.color)
                        child.gave_up = True
                        continue
                    delay = min(0.5 * 2 ** child.restarts, 8.0)
                    self.say(child.entry.name, f"exited with code {code}; restarting in {delay:g} s (policy {child.entry.restart!r})", child.color)
                    child.next_start = time.monotonic() + delay
                elif time.monotonic() >= child.next_start:
                    child.restarts += 1
                    child.next_start = 0.0
                    self._start(child)

    def down(self) -> None:
        """Stop in reverse start order: services, then the recorder, then the router."""
        for child in reversed(self.children):
            self._stop(child)

    def install_signal_handlers(self) -> None:
        def on_signal(signum, _frame):
            if not self.stopping.is_set():
                self.say("sgtm up", f"{signal.Signals(signum).name}: stopping all services")
            self.stopping.set()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)


def default_record_path() -> str:
    return str(Path("runs") / time.strftime("%Y%m%d-%H%M%S.mcap"))


def add_parser(sub) -> None:
    pu = sub.add_parser("up", help="start every service of compose.yaml, recording on")
    pu.add_argument("--compose", default=None, help="compose file (default: ./compose.yaml, else the one shipped with sgtm)")
    pu.add_argument("--record", default=None, help="MCAP file to record to (default: $SGTM_RECORD, else a new file under runs/)")
    pu.add_argument("--bus", default=None, help="Zenoh endpoint (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    pu.add_argument("--cell", default=None, help="robot cell (default: $SGTM_CELL or 'default')")
    pu.add_argument("--join", default=None, metavar="ENDPOINT",
                    help="join the router at ENDPOINT (tcp/HOST:PORT) instead of starting one: a cell on another host (docs/hosts.md)")
    pu.add_argument("--wait", type=float, default=60.0, help="seconds to wait for each service's liveliness")
    pu.add_argument("--profile", action="append", default=None, metavar="NAME",
                    help="compose profile: sim (default: the simulated robot and camera) or real (the YuMi and the "
                         "PhoXi: docs/real_cell.md); repeatable (default: $SGTM_PROFILE, else sim)")
    pu.add_argument("--tls", default=None, metavar="DIR",
                    help="run the cell on mutual TLS with access control, certificates from `sgtm certs --out DIR` "
                         "(default: $SGTM_TLS; none: plain TCP)")


def cell_variables(compose: str | Path | None, bus: str | None, cell: str | None, record: str | None,
                   tls: str | None = None) -> dict[str, str]:
    """SGTM_BUS, SGTM_CELL and SGTM_RECORD (absolute) for `sgtm up` and `sgtm run`, and SGTM_TLS
    (absolute) when there is one: the option given, else the shell's variable, else the `.env`
    beside the compose file, else sgtm's default."""
    from services.bus import bus_endpoints, default_cell

    given = (("SGTM_BUS", bus), ("SGTM_CELL", cell), ("SGTM_RECORD", record), ("SGTM_TLS", tls))
    flags = {k: v for k, v in given if v}
    project = project_dir(compose or default_compose_file())
    known = compose_env(project, flags)
    out = {
        "SGTM_BUS": ",".join(bus_endpoints(known.get("SGTM_BUS"))),
        "SGTM_CELL": default_cell(known.get("SGTM_CELL")),
        "SGTM_RECORD": os.path.abspath(known.get("SGTM_RECORD") or default_record_path()),
    }
    if known.get("SGTM_TLS"):  # a relative DIR is the shell's (an option, $SGTM_TLS) or the project's (.env)
        base = Path.cwd() if "SGTM_TLS" in flags or os.environ.get("SGTM_TLS") else project
        out["SGTM_TLS"] = str((base / known["SGTM_TLS"]).resolve())
    return out


def run(args) -> int:
    """`sgtm up`."""
    from sgtm.cells import CellError, check_free

    compose = Path(args.compose) if args.compose else default_compose_file()
    if args.join and args.bus:
        print("sgtm up: --join ENDPOINT is the bus it joins; give --join or --bus, not both", file=sys.stderr)
        return 2
    try:
        env = cell_variables(compose, args.join or args.bus, args.cell, args.record, args.tls)
        if args.join:  # another host's router carries this cell: its name must be free there
            check_free(env["SGTM_BUS"], env["SGTM_CELL"], env.get("SGTM_TLS"))
        asked = args.profile or [p for p in os.environ.get("SGTM_PROFILE", "").split(",") if p]
        launcher = Launcher(compose, env, with_router=not args.join, profiles=asked)
    except ComposeError as e:
        print(f"sgtm up: {e}", file=sys.stderr)
        return 2
    except CellError as e:  # no router at --join, or the cell's name is taken there
        print(f"sgtm up --join: {e}", file=sys.stderr)
        return 1
    launcher.install_signal_handlers()
    launcher.say("sgtm up", f"compose {launcher.compose_file}, bus {env['SGTM_BUS']}"
                            f"{' (joined: no router of its own)' if args.join else ''}, cell {env['SGTM_CELL']}, "
                            f"profile {','.join(launcher.profiles)}, "
                            f"recording to {env['SGTM_RECORD']}"
                            + (f", mutual TLS with the certificates of {env['SGTM_TLS']}" if "SGTM_TLS" in env else ""))
    return launcher.up(ready_timeout=args.wait)
