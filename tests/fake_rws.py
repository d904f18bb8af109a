"""A fake YuMi controller for tests: a standard-library HTTP server on 127.0.0.1 (in a thread)
answering the RWS 1.0 resources services/robot/rws.py uses, with `?json=1` bodies shaped as
abb-robot-client reads them. It executes the RAPID modules it is sent: it parses each task's
routine (MoveAbsJ jointtargets, converted back with services/robot/units.py; the SmartGripper
calls), runs the two tasks step by step between their WaitSyncTasks (checking both tasks wait
on the same syncidents in the same order and pair their synchronised moves by \\ID), sets the
MuJoCo YuMi model's joints and keeps the tool poses (FK) for assertions.

No digest authentication (the client answers a challenge only if one comes).

Fault switches (attributes, set while it runs):
  fail = {"rw/rapid/execution": 500}   an HTTP status for every request whose path starts so
  delay = {"rw/panel": 5.0}            seconds to wait before answering such requests
  ctrlstate = "motoroff" | "emergencystop" | "motoron"
  cut_after_moves = N                  the motors go off after N moves of a program
  time_scale = s                       wall seconds per second of \\T (0: as fast as it can)
"""
from __future__ import annotations

import json
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlparse

import numpy as np

from services.robot import units, yumi, yumi_plan
from services.robot.rapid import TASKS
from services.robot.rws import MECHUNITS as MECH
_MOVE = re.compile(r"MoveAbsJ \[\[([^\]]+)\],\[([^\]]+)\]\](?:\\ID:=(\d+))?, \w+\\T:=([\d.]+), (fine|z\d+), tool0;")
_PROC = re.compile(r"PROC (\w+)\(\)\n(.*?)\n\s*ENDPROC", re.S)


class ProgramError(ValueError):
    pass


def parse_module(text: str) -> dict[str, list[tuple]]:
    """{routine: ops}; ops ("wait", name), ("move", q_chain, id, T, zone), ("grip", mode, mm),
    ("syncon",), ("syncoff",)."""
    routines = {}
    for name, body in _PROC.findall(text):
        ops = []
        for line in (ln.strip() for ln in body.splitlines() if ln.strip()):
            if line.startswith("WaitSyncTask"):
                ops.append(("wait", line.split()[1].rstrip(",")))
            elif line.startswith("SyncMoveOn"):
                ops.append(("syncon",))
            elif line.startswith("SyncMoveOff"):
                ops.append(("syncoff",))
            elif line.startswith("MoveAbsJ"):
                g = _MOVE.fullmatch(line)
                if not g:
                    raise ProgramError(f"cannot parse {line!r}")
                robax = [float(v) for v in g[1].split(",")]
                ext = [float(v) for v in g[2].split(",")]
                ops.append(("move", units.controller_to_chain(robax, ext[0]), g[3] and int(g[3]), float(g[4]), g[5]))
            elif line == "g_GripIn;":
                ops.append(("grip", "pinch", 0.0))
            elif line == "g_GripOut;":
                ops.append(("grip", "open", 25.0))
            elif line.startswith("g_MoveTo"):
                ops.append(("grip", "cage", float(line.split()[1].rstrip(";"))))
            else:
                raise ProgramError(f"unknown instruction {line!r}")
        routines[name] = ops
    return routines


def _segments(ops):
    segs, cur, names = [], [], []
    for op in ops:
        if op[0] == "wait":
            segs.append(cur)
            names.append(op[1])
            cur = []
        else:
            cur.append(op)
    segs.append(cur)
    return names, segs


class FakeController:
    def __init__(self, time_scale: float = 0.0, port: int = 0):
        self.q = [yumi_plan.home_q(0).copy(), yumi_plan.home_q(1).copy()]  # the arms at home
        self.gripper = ["open", "open"]
        self.ctrlstate = "motoron"
        self.execstate = "stopped"
        self.fail: dict[str, int] = {}
        self.delay: dict[str, float] = {}
        self.cut_after_moves: int | None = None
        self.time_scale = time_scale
        self.files: dict[str, str] = {}
        self.loaded: dict[str, dict] = {}
        self.pp: dict[str, str] = {}
        self.events: list[dict] = []  # {"kind": "move"/"grip", "arm", "mode", "pos"} in execution order
        self.requests: list[str] = []
        self.stop_ns: list[int] = []  # time.time_ns() at each RAPID stop request's arrival (bench/estop.py)
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _reply(self, code: int, body=None):
                data = b"" if body is None else json.dumps(body).encode()
                try:
                    self.send_response(code)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (its timeout)
                    pass

            def _handle(self, method: str):
                u = urlparse(self.path)
                path = u.path.lstrip("/")
                n = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(n) if n else b""
                fake.requests.append(f"{method} {path}")
                for prefix, s in fake.delay.items():
                    if path.startswith(prefix):
                        time.sleep(s)
                for prefix, code in fake.fail.items():
                    if path.startswith(prefix):
                        return self._reply(code)
                try:
                    code, body = fake.handle(method, path, parse_qs(u.query), raw)
                except ProgramError as e:
                    code, body = 400, {"_embedded": {"status": {"code": -1073442813, "msg": str(e)}}}
                self._reply(code, body)

            def do_GET(self):
                self._handle("GET")

            def do_POST(self):
                self._handle("POST")

            def do_PUT(self):
                self._handle("PUT")

        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()

    def close(self):
        self._halt.set()
        self.server.shutdown()
        self.server.server_close()

    # --- resources -----------------------------------------------------------------------
    @staticmethod
    def _state(*items):
        return {"_embedded": {"_state": list(items)}}

    def handle(self, method, path, query, raw):
        action = (query.get("action") or [""])[0]
        form = {k: v[0] for k, v in parse_qs(raw.decode()).items()} if method == "POST" else {}
        if path == "rw/panel/ctrlstate":
            return 200, self._state({"_type": "pnl-ctrlstate", "ctrlstate": self.ctrlstate})
        if path == "rw/rapid/execution" and method == "GET":
            return 200, self._state({"_type": "rap-execution", "ctrlexecstate": self.execstate, "cycle": "once"})
        if path == "rw/rapid/tasks" and method == "GET":
            return 200, self._state(*({"_type": "rap-task-li", "name": t, "type": "normal", "taskstate": "link",
                                       "excstate": "ready", "active": "On", "motiontask": "TRUE"} for t in TASKS))
        if path.startswith("fileservice/") and method == "PUT":
            self.files[path[len("fileservice/"):]] = raw.decode()
            return 201, None
        m_ = re.fullmatch(r"rw/rapid/tasks/(\w+)", path)
        if m_ and method == "POST" and action in ("activate", "deactivate"):
            return 204, None
        if m_ and method == "POST" and action == "loadmod":
            text = self.files.get(form.get("modulepath", ""))
            if text is None:
                raise ProgramError(f"no file {form.get('modulepath')!r}")
            self.loaded[m_[1]] = parse_module(text)
            return 204, None
        m_ = re.fullmatch(r"rw/rapid/tasks/(\w+)/pcp", path)
        if m_ and action == "set-pp-routine":
            if form.get("routine") not in self.loaded.get(m_[1], {}):
                raise ProgramError(f"no routine {form.get('routine')!r} in {m_[1]}")
            self.pp[m_[1]] = form["routine"]
            return 204, None
        if path == "rw/rapid/execution" and action == "start":
            if self.ctrlstate != "motoron":
                raise ProgramError(f"cannot start: {self.ctrlstate}")
            ops = [self.loaded[t][self.pp[t]] for t in TASKS]
            n0, s0 = _segments(ops[0])
            n1, s1 = _segments(ops[1])
            if n0 != n1:
                raise ProgramError("the tasks wait on different syncidents: they would deadlock")
            self._halt.clear()
            self.execstate = "running"
            self._thread = threading.Thread(target=self._execute, args=(list(zip(s0, s1)),), daemon=True)
            self._thread.start()
            return 204, None
        if path == "rw/rapid/execution" and action == "stop":
            self.stop_ns.append(time.time_ns())
            self._halt.set()
            if self._thread is not None:
                self._thread.join(5.0)
            self.execstate = "stopped"
            return 204, None
        m_ = re.fullmatch(r"rw/motionsystem/mechunits/(\w+)/jointtarget", path)
        if m_ and m_[1] in MECH:
            robax, eax = units.chain_to_controller(self.q[MECH.index(m_[1])])
            st = {"_type": "ms-jointtarget", **{f"rax_{i + 1}": f"{v:.6f}" for i, v in enumerate(robax)},
                  "eax_a": f"{eax:.6f}", **{f"eax_{c}": "9E+09" for c in "bcdef"}}
            return 200, self._state(st)
        if path == "logout":
            return 204, None
        return 404, {"_embedded": {"status": {"code": -1, "msg": f"no resource {method} {path}"}}}

    # --- execution -----------------------------------------------------------------------
    def tool(self, arm: int) -> np.ndarray:
        return yumi.tool_pose(arm, self.q[arm])[0]

    def _execute(self, segments):
        moves = 0
        try:
            for left, right in segments:
                per_arm = [[op for op in ops if op[0] in ("move", "grip")] for ops in (left, right)]
                ids = [[op[2] for op in ops if op[0] == "move" and op[2]] for ops in per_arm]
                if ids[0] and ids[1]:  # a synchronised move: point by point, both arms together
                    if ids[0] != ids[1]:
                        raise ProgramError("synchronised moves with unpaired \\ID")
                    pairs = zip(per_arm[0], per_arm[1])
                    for a_op, b_op in pairs:
                        if not self._move({0: a_op, 1: b_op}):
                            return
                        moves += 1
                        if self._cut(moves):
                            return
                    continue
                for arm, ops in enumerate(per_arm):
                    for op in ops:
                        if op[0] == "grip":
                            self._grip(arm, op[1])
                        else:
                            if not self._move({arm: op}):
                                return
                            moves += 1
                            if self._cut(moves):
                                return
        finally:
            self._program_ended()
            self.execstate = "stopped"

    def _grip(self, arm: int, mode: str) -> None:
        self.gripper[arm] = mode
        self.events.append({"kind": "grip", "arm": arm, "mode": mode, "pos": self.tool(arm)})

    def _program_ended(self) -> None:
        """Before the execution state reads stopped (tests/fake_cell.py publishes its world here)."""

    def _cut(self, moves: int) -> bool:
        if self.cut_after_moves is not None and moves >= self.cut_after_moves:
            self.ctrlstate = "motoroff"
            return True
        return False

    def _move(self, ops: dict) -> bool:
        T = max(op[3] for op in ops.values())
        if self.time_scale and self._halt.wait(T * self.time_scale):
            return False
        if self._halt.is_set():
            return False
        for arm, op in ops.items():
            self.q[arm] = op[1]
            if op[4] == "fine":
                self.events.append({"kind": "move", "arm": arm, "pos": self.tool(arm)})
        return True
