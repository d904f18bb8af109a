"""`python -m services.motion --backend yumi --controller http://HOST`: the primitives on a real
ABB YuMi, over Robot Web Services (services/robot/rws.py).

The same contract as the mujoco backend (services/motion/service.py SimMotion): a
PrimitiveResult per command, refusals ("refused: ...") from the same planning and safety
checks before anything moves (services/motion/primitives.py plan_*, services/robot/safety.py),
the epoch, the emergency stop (`motion/stop`: the controller's RAPID execution is stopped,
answered on `motion/stopped`). After each command the robot's state, read from the
controller's joints, is published on `motion/robot`; there is no `motion/state` nor
`motion/truth` (no simulated world).

Each primitive's waypoints become YuMi motions (services/robot/yumi_plan.py: IK, joint-jump
checks, timing) and one RAPID module (services/robot/rapid.py), run on both motion tasks.
A controller that fails (HTTP errors, no answer, motors off, emergency stop) is answered
"refused: controller ..." when nothing was sent yet, "failed: controller ..." once a program
was sent; every wait is bounded.

ResetWorld on the real cell: both arms home with open grippers, then an operator confirms the
cable is laid out (`--confirm-reset stdin`: the prompt in the service's log, answered on its
standard input; `bus`: a ResetPending on `motion/reset_pending`, answered by `sgtm run`'s
prompt (what `sgtm up --profile real` uses: the services it starts have no terminal); `auto`:
confirmed at once, for the fake controller and tests). The tier and
seed only label the rollout: the cell's cable is what the operator laid.

Planned here: every primitive but PhysicalTrace (Exposure, CagePinchDilation and its partial
form, ReidemeisterMove and its staged form, CageCageDilation, Shake, ResetWorld). PhysicalTrace
is refused with its reason: its knot check is a strand held back at the cage's jaws, which the
simulation reads off its contacts (services/world/world.py cage_walls) and the YuMi has no
sensor for (the SmartGripper reports its jaws' position, not a strand pushing on them).
"""
from __future__ import annotations

import logging
import secrets
import sys
import threading
import time
from typing import Callable

import mujoco
import numpy as np

from schemas import messages as m
from services.motion import primitives as P
from services.robot import DEFAULT_SPEED, ik, rapid, safety, yumi
from services.robot.rws import Controller, ControllerError, Stopped
from services.robot.yumi_plan import Planner
from services.world.world import APPROACH_HEIGHT, APPROACH_SPEED

log = logging.getLogger("sgtm.motion.yumi")

WIDTH = {"open": 0.025, "cage": rapid.CAGE_MM / 1000.0, "pinch": 0.007}  # SmartGripper: 0-25 mm stroke
JOINT_TOL = 0.01  # rad: after a program the arms are where it ends, or it did not finish


def _grasp(pn: Planner, arm, xyz, mode: str) -> None:
    """Over the point, down onto it and close, at the mujoco backend's approach (World.pinch, cage)."""
    pn.grasp(arm, xyz, mode, DEFAULT_SPEED, APPROACH_HEIGHT, APPROACH_SPEED)


def auto_confirm(cmd: m.ResetWorld) -> bool:
    return True


def stdin_confirm(cmd: m.ResetWorld, timeout_s: float = 600.0) -> bool:
    """The operator lays the cable and presses Enter on the service's terminal."""
    log.warning("RESET %s (tier %d, seed %d): lay the cable out on the table, then press Enter here",
                cmd.id, cmd.tier, cmd.seed)
    got = threading.Event()

    def read():
        sys.stdin.readline()
        got.set()
    threading.Thread(target=read, daemon=True).start()
    return got.wait(timeout_s)


class BusConfirm:
    """`--confirm-reset bus`: the reset's ResetPending on `motion/reset_pending`, repeated every
    `every_s` (a client that joins late still sees it), until a ResetConfirmed with its id comes
    on `motion/reset_confirm` (`sgtm run` prompts its operator) or `timeout_s` passes."""

    def __init__(self, bus, timeout_s: float = 600.0, every_s: float = 5.0):
        self.bus, self.timeout_s, self.every_s = bus, timeout_s, every_s
        self.cv = threading.Condition()
        self.answers: dict[str, bool] = {}
        bus.subscribe_typed("motion", "reset_confirm", self._on_answer)

    def _on_answer(self, a: m.ResetConfirmed) -> None:
        with self.cv:
            self.answers[a.id] = a.confirmed
            self.cv.notify_all()
        log.info("reset %s %s by %s", a.id, "confirmed" if a.confirmed else "declined", a.sender or "?")

    def __call__(self, cmd: m.ResetWorld) -> bool:
        log.warning("RESET %s (tier %d, seed %d): waiting for an operator to lay the cable out and confirm "
                    "(`sgtm run` prompts for it)", cmd.id, cmd.tier, cmd.seed)
        deadline = time.monotonic() + self.timeout_s
        with self.cv:
            while cmd.id not in self.answers:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.bus.publish("motion", "reset_pending", m.ResetPending(id=cmd.id, tier=cmd.tier, seed=cmd.seed,
                                                                           timeout_s=self.timeout_s))
                self.cv.wait(min(self.every_s, left))
            return self.answers.pop(cmd.id)


class YumiMotion:
    def __init__(self, bus, controller: Controller, stopper: Controller | None = None,
                 confirm_reset: Callable[[m.ResetWorld], bool] = auto_confirm):
        self.bus, self.ctl = bus, controller
        self.stopper = stopper or controller  # the emergency stop's own client (the bus's thread)
        self.confirm_reset = confirm_reset
        self.lock = threading.Lock()
        self.moving = False
        self.stop: m.EmergencyStop | None = None
        self.unconfirmed: m.EmergencyStop | None = None
        self.mode = ["open", "open"]
        self.seq = 0
        self.t0 = time.monotonic()
        self.epoch = secrets.token_hex(6)
        self.last_program = ""  # the last RAPID module sent (tests, logs)

    # --- the emergency stop (as SimMotion's) ----------------------------------------------
    def on_stop(self, stop: m.EmergencyStop) -> None:
        with self.lock:
            if stop.release:
                self.stop, self.unconfirmed = None, None
                self._confirm(stop, halted=False, during_motion=False)
                return
            self.stop = stop
            moving = self.moving
            if moving:
                self.unconfirmed = stop
        try:
            self.stopper.stop()
        except ControllerError as e:
            log.error("emergency stop: %s", e)
        if not moving:
            self._confirm(stop, halted=True, during_motion=False)
        log.warning("EMERGENCY STOP from %s: %s", stop.sender or "?", stop.reason or "no reason given")

    def _confirm(self, stop, halted: bool, during_motion: bool, detail: str = "") -> None:
        self.bus.publish("motion", "stopped", m.MotionHalted(stop_stamp_ns=stop.stamp_ns, halted_ns=time.time_ns(),
                                                             halted=halted, during_motion=during_motion,
                                                             backend="yumi", detail=detail))

    # --- commands ------------------------------------------------------------------------
    def _result(self, cmd, status: str, reason: str = "", **kw) -> m.PrimitiveResult:
        return m.PrimitiveResult(id=cmd.id, primitive=cmd.__struct_config__.tag, status=status, reason=reason,
                                 state_seq=self.seq, epoch=self.epoch, **kw)

    def plan(self, cmd) -> Callable[[Planner], list[bool]]:
        """Check the command (the mujoco backend's checks, in its order) and return what plans
        it on a Planner (it returns the grasps attempted); Refusal says why not."""
        if isinstance(cmd, m.Exposure):
            pl = P.plan_exposure(cmd.grasp, cmd.target, cmd.arm)

            def run(pn: Planner):
                _grasp(pn, pl.arm, pl.grasp, "pinch")
                for xyz in (pl.lift, pl.carry, pl.target):
                    pn.move({pl.arm: xyz}, DEFAULT_SPEED)
                pn.release_and_home((pl.arm,), DEFAULT_SPEED)
                return [True]
            return run
        if isinstance(cmd, (m.CagePinchDilation, m.PartialCagePinchDilation)):
            if isinstance(cmd, m.CagePinchDilation):
                pl = P.plan_cage_pinch(cmd.cage, cmd.pinch, cmd.separation_m, cmd.cage_arm, cmd.lift_m,
                                       cmd.wrist_amplitude_rad, cmd.wrist_frequency_hz, cmd.layout_forward_m)
            else:
                pl = P.plan_cage_pinch(cmd.cage, cmd.pinch, P.partial_separation(cmd), cmd.cage_arm, cmd.lift_m,
                                       0.0, 0.0, 0.0)

            def run(pn: Planner):
                _grasp(pn, pl.arm_p, pl.pinch, "pinch")
                _grasp(pn, pl.arm_c, pl.cage, "cage")
                pn.move(pl.up, DEFAULT_SPEED)
                pn.move(pl.pull, DEFAULT_SPEED, pl.wrist_amp, pl.wrist_hz)
                pn.move(pl.lay, DEFAULT_SPEED)
                pn.release_and_home((pl.arm_c, pl.arm_p), DEFAULT_SPEED)
                return [True, True]
            return run
        if isinstance(cmd, (m.ReidemeisterMove, m.IncrementalReidemeisterStage)):
            staged = isinstance(cmd, m.IncrementalReidemeisterStage)
            if staged:
                P.check_stage(cmd.stage, cmd.n_stages)
            pl = P.plan_reidemeister(cmd.left_grasp, cmd.right_grasp, cmd.lift_m, cmd.spread_m,
                                     True if staged else cmd.layout)
            stage, last = (cmd.stage, cmd.n_stages - 1) if staged else (None, None)

            def run(pn: Planner):  # a whole move (stage None), or one stage of the staged form
                if stage in (None, 0):  # grasp both, rise
                    for arm, xyz in (("left", pl.left), ("right", pl.right)):
                        _grasp(pn, arm, xyz, "pinch")
                    pn.move(pl.path[0], DEFAULT_SPEED)
                    if stage == 0:
                        return [True, True]
                elif stage < last:  # holding: a share of the way out
                    pn.move(P.stage_waypoint(pl, stage, last + 1), DEFAULT_SPEED)
                    return []
                for wp in pl.path[1:]:  # out, lay down, let go
                    pn.move(wp, DEFAULT_SPEED)
                pn.release_and_home(("left", "right"), DEFAULT_SPEED)
                return [True, True] if stage is None else []
            return run
        if isinstance(cmd, m.CageCageDilation):
            pl = P.plan_cage_cage(cmd.a, cmd.b, cmd.separation_m, cmd.lift_m)

            def run(pn: Planner):
                for arm, xyz in ((pl.arm_a, pl.a), (pl.arm_b, pl.b)):
                    _grasp(pn, arm, xyz, "cage")
                for wp in (pl.up, pl.pull, pl.lay):
                    pn.move(wp, DEFAULT_SPEED)
                pn.release_and_home((pl.arm_a, pl.arm_b), DEFAULT_SPEED)
                return [True, True]
            return run
        if isinstance(cmd, m.Shake):
            pl = P.plan_shake(cmd.grasp, cmd.place, cmd.lift_m, cmd.amplitude_m, cmd.frequency_hz, cmd.cycles,
                              cmd.seed, cmd.arm)

            def run(pn: Planner):
                _grasp(pn, pl.arm, pl.grasp, "pinch")
                for k, xyz in enumerate(pl.path):
                    stroke = 2 <= k < len(pl.path) - 1
                    pn.move({pl.arm: xyz}, pl.speed if stroke else DEFAULT_SPEED)
                pn.release_and_home((pl.arm,), DEFAULT_SPEED)
                return [True]
            return run
        if isinstance(cmd, m.PhysicalTrace):
            raise P.Refusal("PhysicalTrace is not planned for the YuMi backend: its knot check is a strand held "
                            "back at the cage's jaws, which the YuMi has no sensor for")
        if isinstance(cmd, m.ResetWorld):
            if cmd.tier not in (1, 2, 3) or cmd.seed < 0:
                raise P.Refusal(f"no initial state for tier {cmd.tier}, seed {cmd.seed} (tiers 1-3, seeds >= 0)")

            def run(pn: Planner):
                for a in (0, 1):
                    pn.grip(a, "open")
                pn.release_and_home(("left", "right"), DEFAULT_SPEED)
                return []
            return run
        tag = cmd.__struct_config__.tag
        if isinstance(cmd, m.MotionCommand):
            raise P.Refusal(f"{tag} is not yet planned for the YuMi backend")
        raise P.Refusal(f"{tag} is not a primitive")

    def __call__(self, cmd: m.Message) -> m.PrimitiveResult:
        with self.lock:
            if self.stop is not None:
                s = self.stop
                return self._result(cmd, "error", f"halted: emergency stop in force ({s.reason or 'no reason given'}; "
                                                  f"`sgtm stop --release` releases it)")
            if getattr(cmd, "epoch", "") and cmd.epoch != self.epoch:
                return self._result(cmd, "error", f"restarted: this motion service (epoch {self.epoch}) started after "
                                                  f"the reset the command was planned on (epoch {cmd.epoch})")
        try:
            safety.check_finite(cmd)
            how = self.plan(cmd)
        except P.Refusal as e:
            return self._result(cmd, "error", f"refused: {e}")
        try:  # nothing sent yet: a controller that cannot move refuses
            self.ctl.require_motors_on()
            q = {a: self.ctl.joints(a) for a in (0, 1)}
        except ControllerError as e:
            return self._result(cmd, "error", f"refused: controller: {e}")
        pn = Planner(q)
        try:
            grasped = how(pn)
        except (P.Refusal, ik.Unreachable) as e:
            return self._result(cmd, "error", f"refused: {e}")
        text = rapid.module_text(pn.steps, f"{cmd.__struct_config__.tag} {cmd.id}")
        self.last_program = text
        with self.lock:
            if self.stop is not None:
                return self._result(cmd, "error", "halted: emergency stop in force")
            self.moving = True
        t0 = time.monotonic()
        try:
            self.ctl.run(rapid.MODULE, text, dict(zip(rapid.TASKS, rapid.ROUTINES)), deadline_s=3 * pn.robot_time_s + 5.0,
                         should_stop=lambda: self.stop is not None)
            end = {a: self.ctl.joints(a) for a in (0, 1)}
            for a, qa in pn.q.items():
                off = float(np.max(np.abs(end[a] - qa)))
                if off > JOINT_TOL:
                    raise ControllerError(f"the {('left', 'right')[a]} arm stopped {off:.3f} rad from the "
                                          f"program's end: the program did not run to its end")
            for step in pn.steps:
                if isinstance(step, rapid.Grip):
                    self.mode[step.arm] = step.mode
            if isinstance(cmd, m.ResetWorld) and not self.confirm_reset(cmd):
                return self._finish(cmd, "error", "failed: no operator confirmed the cable is laid out")
            return self._finish(cmd, "ok", robot_time_s=round(pn.robot_time_s, 6), grasped=grasped)
        except Stopped as e:
            return self._finish(cmd, "error", f"halted: {e}", robot_time_s=round(time.monotonic() - t0, 3))
        except ControllerError as e:
            log.error("%s: controller: %s", cmd.id, e)
            return self._finish(cmd, "error", f"failed: controller: {e}")
        finally:
            with self.lock:
                self.moving = False
                if self.unconfirmed is not None:
                    self._confirm(self.unconfirmed, halted=True, during_motion=True,
                                  detail=f"{cmd.__struct_config__.tag} halted")
                    self.unconfirmed = None

    def _finish(self, cmd, status: str, reason: str = "", **kw) -> m.PrimitiveResult:
        self.publish_robot()
        return self._result(cmd, status, reason, **kw)

    def publish_robot(self) -> m.RobotState | None:
        """The robot as the controller reports it, on `motion/robot`; None if it cannot be read."""
        try:
            q = [self.ctl.joints(a) for a in (0, 1)]
        except ControllerError as e:
            log.error("robot state: %s", e)
            return None
        self.seq += 1
        pos, quat = [], []
        for a in (0, 1):
            p, R = yumi.tool_pose(a, q[a])
            w = np.empty(4)
            mujoco.mju_mat2Quat(w, R.ravel())
            pos.append(tuple(float(v) for v in p))
            quat.append(tuple(float(v) for v in w))
        st = m.RobotState(seq=self.seq, time_s=time.monotonic() - self.t0,
                          joint_names=yumi.arm_joints(0) + yumi.arm_joints(1),
                          joints=[float(v) for v in np.concatenate(q)], joints_valid=(True, True),
                          gripper_width_m=tuple(WIDTH[k] for k in self.mode), gripper_mode=tuple(self.mode),
                          tool_pos=tuple(pos), tool_quat=tuple(quat))
        self.bus.publish("motion", "robot", st)
        return st
