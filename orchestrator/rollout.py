"""One rollout: reset the world to (tier, seed), run the policy step by step over the bus, and
measure it the way the paper does (Task Objective and Metrics).

The policy talks to the services through `BusCell`; the runner alone reads the world's ground
truth (`motion/truth`, evaluation only) to record the knots over time, whether the cable ended
untangled, and the failure mode. Rollout time counts as on the robot and is deterministic: the
simulated seconds of every motion plus a fixed charge per perception call; wall time is
measured beside it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Callable

import msgspec
import numpy as np

from orchestrator import pixels
from orchestrator.config import Sgtm1Config, policy_config
from orchestrator.policy import Policy
from schemas import codec
from schemas import messages as m
from services.bus import Bus, BusError, BusTimeout, MissingServices, RemoteError, ServiceGone, provenance
from services.bus.frames import UNRESOLVED

log = logging.getLogger("sgtm.orchestrator")

PERCEPTION = ("sensing", "detection", "tracing", "cagepinch")
SERVICES = ("motion", *PERCEPTION)
TIMEOUT_S = {"sensing": 60.0, "detection": 60.0, "tracing": 60.0, "cagepinch": 60.0, "motion": 900.0}
MAX_IDLE_STEPS = 3  # steps in a row with nothing to act on end the rollout ("stuck")


class SystemFailure(RuntimeError):
    """A service did not answer after its retries, or failed: the paper's failure mode D."""


class BusCell:
    """The policy's cell over the bus: each call retried, each charged in robot time."""

    def __init__(self, bus: Bus, perception_charge_s: float = 1.0, retries: int = 2,
                 on_decision: Callable[[m.PolicyDecision], None] | None = None,
                 on_motion: Callable[[m.PrimitiveResult], None] | None = None,
                 timeouts: dict[str, float] | None = None, revive_s: float = 20.0, frame_refs: bool = True):
        self.bus, self.charge, self.retries = bus, perception_charge_s, retries
        self.timeouts = TIMEOUT_S | (timeouts or {})
        self.revive_s = revive_s
        self.on_decision, self.on_motion = on_decision, on_motion
        self.robot_time_s = 0.0
        self.state_seq = 0
        self.epoch = ""  # the motion service's, from the reply to the reset (services/motion/service.py)
        self.calls: Counter = Counter()
        self.frame_refs = frame_refs  # perception requests refer to sensing's frames (False: carry them)

    def call(self, service: str, request: m.Message):
        # one id and stamp for every retry: the service answers a repeat without acting again
        request = msgspec.structs.replace(request, id=self.bus.next_id(), stamp_ns=codec.now_ns())
        self.calls[service] += 1
        why = ""
        for attempt in range(self.retries + 1):
            try:
                reply = self.bus.call(service, request, timeout=self.timeouts[service], watch_s=2.0)
                break
            except (BusTimeout, ServiceGone) as e:
                why = str(e)
                log.warning("%s (try %d of %d)", e, attempt + 1, self.retries + 1)
                try:  # a service restarted by its supervisor answers the retry
                    self.bus.wait_for([service], timeout=self.revive_s)
                except MissingServices:
                    pass
            except RemoteError as e:
                raise SystemFailure(str(e)) from None
        else:
            raise SystemFailure(f"{service} did not answer {type(request).__name__} after {self.retries + 1} tries: {why}")
        if service in PERCEPTION:
            self.robot_time_s += self.charge
        return reply

    # --- the policy's Cell -------------------------------------------------------------------

    def frame(self) -> m.CameraFrame:
        return self.call("sensing", m.FrameRequest(id="", min_state_seq=self.state_seq, epoch=self.epoch))

    def detect(self, frame: m.CameraFrame, threshold: float | None = None) -> m.DetectResult:
        return self._perceive("detection", frame, lambda f: m.DetectRequest(id="", frame=f, threshold=threshold))

    def trace(self, frame, start, mode, targets, possible_knots=()) -> m.TraceResult:
        return self._perceive("tracing", frame, lambda f: m.TraceRequest(
            id="", frame=f, start=tuple(map(float, start)), mode=mode, targets=list(targets),
            possible_knots=list(possible_knots)))

    def cagepinch(self, frame, box, tail, members: int) -> m.CagePinchResult:
        return self._perceive("cagepinch", frame, lambda f: m.CagePinchRequest(
            id="", frame=f, crop_box=tuple(box), trace_tail=list(tail), want_heatmaps=True, members=members))

    def _perceive(self, service: str, frame: m.CameraFrame, request: Callable[[m.FrameOrRef], m.Message]):
        """A perception call with the frame by reference (sensing's reply carried it, and the
        recording holds it, once); inline when the frame has no digest or the service never saw
        it (one restarted since the frame was taken)."""
        if self.frame_refs and frame.digest:
            try:
                return self.call(service, request(frame.ref()))
            except SystemFailure as e:
                if UNRESOLVED not in str(e):
                    raise
                log.warning("%s; sending the frame inline", e)
        return self.call(service, request(frame))

    def move(self, command: m.MotionCommand) -> m.PrimitiveResult:
        if not isinstance(command, m.ResetWorld):  # planned on the world of the rollout's reset
            command = msgspec.structs.replace(command, epoch=self.epoch)
        r = self.call("motion", command)
        if r.status == "error" and r.reason.startswith("halted"):  # an emergency stop ends the rollout
            raise SystemFailure(f"motion {r.reason}")
        if isinstance(command, m.ResetWorld):
            self.epoch = r.epoch
        elif self.epoch and r.epoch != self.epoch:  # a restarted motion service holds another world
            raise SystemFailure(f"motion {r.reason if r.reason.startswith('restarted') else 'restarted: another epoch'}")
        self.robot_time_s += r.robot_time_s
        self.state_seq = max(self.state_seq, r.state_seq)
        if self.on_motion:
            self.on_motion(r)
        return r

    def decide(self, decision: m.PolicyDecision) -> None:
        if self.on_decision:
            self.on_decision(decision)


class TruthTracker:
    """The world's ground truth by state sequence number (evaluation only), of the motion
    epoch `epoch` (the rollout's reset's: a restarted motion service numbers its own states)."""

    def __init__(self, bus: Bus):
        self.by_seq: dict[tuple[str, int], m.GroundTruth] = {}
        self.epoch = ""
        self.cv = threading.Condition()
        self.sub = bus.subscribe_typed("motion", "truth", self._on_truth)

    def close(self) -> None:
        self.sub.undeclare()

    def _on_truth(self, gt: m.GroundTruth) -> None:
        with self.cv:
            self.by_seq[(gt.epoch, gt.seq)] = gt
            self.cv.notify_all()

    def get(self, seq: int, timeout: float = 10.0) -> m.GroundTruth:
        with self.cv:
            if not self.cv.wait_for(lambda: (self.epoch, seq) in self.by_seq, timeout):
                raise SystemFailure(f"no ground truth for world state {seq} from motion within {timeout:g} s")
            return self.by_seq[(self.epoch, seq)]

    def any_within(self, seq: int, timeout: float) -> bool:
        """Whether the ground truth of state `seq` comes within `timeout` s: the simulated motion
        service publishes it before it replies; a real cell's never does."""
        with self.cv:
            return self.cv.wait_for(lambda: (self.epoch, seq) in self.by_seq, timeout)


def make_policy(cell, name: str, seed: int, settings: dict | None = None) -> Policy:
    """The policy called `name` over `cell`, with `settings` changed from its defaults."""
    cfg = policy_config(name, settings)
    if isinstance(cfg, Sgtm1Config):
        from orchestrator.sgtm1 import Sgtm1Policy

        return Sgtm1Policy(cell, cfg, seed)
    return Policy(cell, cfg, seed)


TRUTH_WAIT_S = 3.0  # after the reset's reply: its ground truth comes within this, or none will (a real cell)


def provenance_of(bus: Bus, timeout_s: float = 5.0) -> dict[str, dict[str, str]]:
    """What each process of the cell runs (its Pong's info: version, commit, weights' sha256),
    the orchestrator's own included; a service that does not answer is marked so."""
    out = {"orchestrator": provenance.process_info()}
    for s in SERVICES:
        try:
            pong = bus.call(s, m.Ping(id=""), timeout=timeout_s)
            out[s] = dict(pong.info) if isinstance(pong, m.Pong) else {"error": f"answered {type(pong).__name__}"}
        except BusError as e:
            out[s] = {"error": str(e).split(";")[0][:200]}
    return out


def failure_mode(state: str, done: bool, untangled: bool | None, in_time: bool, final: m.GroundTruth | None) -> str | None:
    """The paper's failure modes: A timeout, B cable or a knot outside the reachable workspace,
    C false termination, D system error; None for a verified rollout (or one cut short).
    Without ground truth (`untangled` None), only what the policy saw: D, A for no DONE in
    time, None for a DONE (whether it was right, only a person at the cell can tell)."""
    if state == "error":
        return "D"
    if state == "cut":
        return None
    if untangled is None:
        return None if done and in_time else "A"
    if done and untangled and in_time:
        return None
    if done and not untangled:
        return "C"
    if done:  # untangled and verified, but after the time limit: a timeout, wherever the cable lies
        return "A"
    if final is not None:
        knot_out = bool(final.knot_list) and not pixels.within_reach(np.array([k.cage for k in final.knot_list])).all()
        if final.outside_workspace >= 0.5 or knot_out:
            return "B"
    return "A"


def run_rollout(bus: Bus, req: m.RunRollout, publish: bool = True, retries: int = 2, revive_s: float = 20.0,
                inline_frames: bool = False) -> m.RolloutReport:
    policy_config(req.policy, req.settings)  # an unknown policy or setting: refused before the reset
    wall0 = time.perf_counter()
    truth = TruthTracker(bus)
    knots: list[tuple[float, int]] = []
    cell = BusCell(bus, req.perception_charge_s, retries=retries, revive_s=revive_s,
                   on_decision=(lambda d: bus.publish("orchestrator", "decision", d)) if publish else None,
                   frame_refs=not inline_frames)

    def status(state: str, step: int, detail: str = "") -> None:
        if publish:
            bus.publish("orchestrator", "status", m.RolloutStatus(
                id=req.id, cell=bus.cell, tier=req.tier, seed=req.seed, policy=req.policy, state=state, step=step,
                robot_time_s=round(cell.robot_time_s, 3), wall_time_s=round(time.perf_counter() - wall0, 3), detail=detail))

    steps: list[m.StepRecord] = []
    state, detail, done, done_time, has_truth = "running", "", False, None, True
    final: m.GroundTruth | None = None
    status("starting", 0, f"reset to tier {req.tier}, seed {req.seed}")
    prov = provenance_of(bus)
    try:
        r = cell.move(m.ResetWorld(id="", tier=req.tier, seed=req.seed))
        if r.status != "ok":
            raise SystemFailure(f"reset refused: {r.reason}")
        cell.robot_time_s = 0.0  # the reset is not part of the rollout
        truth.epoch = r.epoch
        has_truth = truth.any_within(r.state_seq, TRUTH_WAIT_S)
        if has_truth:
            final = truth.get(r.state_seq)
            knots.append((0.0, final.knots))
            cell.on_motion = lambda res: knots.append((round(cell.robot_time_s, 3), truth.get(res.state_seq).knots))
        else:
            log.warning("no ground truth in cell %r: knots and untangled reported as unknown", bus.cell)
        policy = make_policy(cell, req.policy, req.seed, req.settings)
        idle = 0
        for k in range(10**6):
            if cell.robot_time_s >= req.time_limit_s:
                state = "timeout"
                break
            if req.max_steps and k >= req.max_steps:
                state = "cut"
                break
            t_robot, t_wall = cell.robot_time_s, time.perf_counter()
            out = policy.step(k, t_robot)
            steps.append(m.StepRecord(step=k, branch=out.decision.branch, primitives=out.primitives,
                                      robot_time_s=round(cell.robot_time_s - t_robot, 3),
                                      wall_time_s=round(time.perf_counter() - t_wall, 3)))
            status("running", k + 1, out.decision.branch)
            if out.done:
                state, done, done_time = "done", True, round(cell.robot_time_s, 3)
                break
            idle = 0 if out.primitives else idle + 1
            if idle >= MAX_IDLE_STEPS:
                state, detail = "stuck", f"{idle} steps in a row with nothing to act on"
                break
        final = truth.get(cell.state_seq) if has_truth else None
    except (SystemFailure, BusError) as e:
        state, detail = "error", str(e)
        log.error("rollout ends with a system error: %s", e)
    finally:
        truth.close()  # one subscription per rollout, not one more for every rollout served
    untangled = (final.knots == 0) if final is not None else None
    in_time = done_time is not None and done_time <= req.time_limit_s
    report = m.RolloutReport(
        id=req.id, cell=bus.cell, tier=req.tier, seed=req.seed, policy=req.policy, state=state,
        untangled=untangled, done=done, knots_initial=knots[0][1] if knots else -1, knots_over_time=knots,
        robot_time_s=round(cell.robot_time_s, 3), wall_time_s=round(time.perf_counter() - wall0, 3),
        actions=sum(1 for s in steps if s.primitives), failure_mode=failure_mode(state, done, untangled, in_time, final),
        done_time_s=done_time, steps=steps, calls=dict(cell.calls), detail=detail, settings=dict(req.settings),
        provenance=prov, ground_truth=has_truth)
    status(state, len(steps), detail or state)
    return report


def report_json(r: m.RolloutReport) -> dict:
    """The `sgtm run --json` object: the issue's keys first, then the rest of the report."""
    from schemas import to_plain

    d = to_plain(r)
    d.pop("type", None)
    d.pop("stamp_ns", None)
    head = {k: d.pop(k) for k in ("untangled", "done", "knots_over_time", "robot_time_s", "wall_time_s",
                                  "actions", "failure_mode")}
    head["knots_over_time"] = [list(x) for x in head["knots_over_time"]]
    return head | d

