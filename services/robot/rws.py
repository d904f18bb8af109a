"""The YuMi's controller over ABB Robot Web Services 1.0 (RobotWare 6), through
`abb-robot-client`'s RWS class: upload a RAPID module to HOME, load it into each motion task,
set each task's program pointer to its routine, start, poll until execution has stopped.

Every HTTP call has a timeout (the client itself sets none) and is retried on a timeout, a
lost connection or a 503 (too many connections); whatever still fails is a ControllerError
whose message says what and why. Nothing here waits without a bound.

Resources used (the fake, tests/fake_rws.py, answers exactly these):
  GET  rw/panel/ctrlstate                        motors on / off, emergency stop
  GET  rw/rapid/execution                        running / stopped
  GET  rw/rapid/tasks                            (the client's start: activate the motion tasks)
  POST rw/rapid/tasks/{task}?action=activate
  PUT  fileservice/$HOME/{module}.mod            the module's text
  POST rw/rapid/tasks/{task}?action=loadmod      modulepath, replace
  POST rw/rapid/tasks/{task}/pcp?action=set-pp-routine   module, routine, userlevel
  POST rw/rapid/execution?action=start           cycle once, the tasks given
  POST rw/rapid/execution?action=stop
  GET  rw/motionsystem/mechunits/{ROB_L,ROB_R}/jointtarget
"""
from __future__ import annotations

import logging
import time
from typing import Callable

import numpy as np
import requests

from services.robot import units

log = logging.getLogger("sgtm.rws")

MECHUNITS = ("ROB_L", "ROB_R")


# abb-robot-client 0.4.0 raises this message for an HTTP 503 (and "HTTP error 500" for a 500)
_CLIENT_503 = "Robot returning 500 Internal Server Error"


class ControllerError(RuntimeError):
    """A controller call that failed (after its retries); the message says which and why."""


class Stopped(RuntimeError):
    """The program was stopped by an emergency stop of ours."""


class _TimeoutSession(requests.Session):
    def __init__(self, timeout_s: float):
        super().__init__()
        self.timeout_s = timeout_s

    def request(self, *a, **kw):
        kw.setdefault("timeout", self.timeout_s)
        return super().request(*a, **kw)


class Controller:
    def __init__(self, url: str, user: str | None = None, password: str | None = None, timeout_s: float = 2.0,
                 retries: int = 2, poll_s: float = 0.05):
        from abb_robot_client.rws import RWS

        self.url = url.rstrip("/")
        self.rws = RWS(self.url, user, password)
        self.rws._session = _TimeoutSession(timeout_s)  # the client's calls have no timeout of their own
        self.timeout_s, self.retries, self.poll_s = timeout_s, retries, poll_s

    def _call(self, what: str, fn: Callable, *a, **kw):
        last = ""
        for attempt in range(self.retries + 1):
            try:
                return fn(*a, **kw)
            except (requests.Timeout, requests.ConnectionError) as e:
                last = f"{type(e).__name__}: no answer within {self.timeout_s} s" if isinstance(e, requests.Timeout) \
                    else f"cannot connect ({type(e).__name__})"
            except Exception as e:  # the client raises bare Exception for HTTP errors, ABBException for RWS's
                msg = str(e) or type(e).__name__
                if msg == _CLIENT_503:
                    msg = "HTTP 503 (the controller is busy: too many connections)"
                if "503" not in msg:
                    raise ControllerError(f"{what}: {msg}") from None
                last = msg
            log.warning("%s: %s (try %d of %d)", what, last, attempt + 1, self.retries + 1)
        raise ControllerError(f"{what}: {last} (after {self.retries + 1} tries)")

    # --- state ---------------------------------------------------------------------------
    def controller_state(self) -> str:
        return self._call("reading the controller state", self.rws.get_controller_state)

    def execution_state(self) -> str:
        return self._call("reading the execution state", self.rws.get_execution_state).ctrlexecstate

    def joints(self, arm: int) -> np.ndarray:
        jt = self._call(f"reading {MECHUNITS[arm]}'s joints", self.rws.get_jointtarget, MECHUNITS[arm])
        return units.controller_to_chain(jt.robax, jt.extax[0])

    def require_motors_on(self) -> None:
        s = self.controller_state()
        if s != "motoron":
            why = {"motoroff": "the motors are off", "emergencystop": "the controller is in emergency stop",
                   "guardstop": "a guard stop is in force", "emergencystopreset": "the emergency stop is not reset"}
            raise ControllerError(f"controller state {s}: {why.get(s, 'not ready to move')}")

    # --- programs ------------------------------------------------------------------------
    def stop(self) -> None:
        self._call("stopping RAPID execution", self.rws.stop)

    def load(self, module: str, text: str, routines: dict[str, str]) -> None:
        """Upload `text` as HOME/{module}.mod, load it into each task of `routines` and set that
        task's program pointer to its routine."""
        path = f"$HOME/{module}.mod"
        self._call(f"uploading {path}", self.rws.upload_file, path, text.encode())
        for task, routine in routines.items():
            self._call(f"loading {path} into {task}", self.rws._do_post, f"rw/rapid/tasks/{task}?action=loadmod",
                       {"modulepath": path, "replace": "true"})
            self._call(f"setting {task}'s program pointer to {routine}", self.rws._do_post,
                       f"rw/rapid/tasks/{task}/pcp?action=set-pp-routine",
                       {"module": module, "routine": routine, "userlevel": "false"})

    def run(self, module: str, text: str, routines: dict[str, str], deadline_s: float,
            should_stop: Callable[[], bool] = lambda: False) -> float:
        """Load and run the program; return the seconds it ran. ControllerError when a call
        fails, the motors go off or it outlasts `deadline_s` (then it is stopped); Stopped when
        `should_stop()` turned true (it is stopped)."""
        self.require_motors_on()
        self.load(module, text, routines)
        self._call("starting RAPID execution", self.rws.start, "once", list(routines))
        t0 = time.monotonic()
        while True:
            if should_stop():
                self.stop()
                raise Stopped("stopped by an emergency stop")
            if self.execution_state() == "stopped":
                break
            if time.monotonic() - t0 > deadline_s:
                self.stop()
                raise ControllerError(f"the program did not finish within {deadline_s:.1f} s; stopped")
            time.sleep(self.poll_s)
        took = time.monotonic() - t0
        self.require_motors_on()  # a motion cut short by the motors going off also stops execution
        return took

    def close(self) -> None:
        self.rws.close()
