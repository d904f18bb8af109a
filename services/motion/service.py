"""`python -m services.motion --backend mujoco`: executes primitive commands.

Backend `mujoco` owns the simulated world: after each command it publishes the world's state
on `motion/state` (what sensing renders), the robot's state on `motion/robot` (joints from IK
of the grippers' poses, services/motion/robot_state.py) and the ground truth on `motion/truth`
(evaluation only), before it replies, so a frame asked for after the reply shows the new state.
Backend `yumi` (`--controller http://HOST`, user and password from SGTM_RWS_USER /
SGTM_RWS_PASSWORD) drives a real ABB YuMi over Robot Web Services: services/motion/yumi_backend.py.

A command during which the physics blows up (services/world/world.py `Unstable`: a MuJoCo
bad-state warning, a non-finite or absurd velocity) is answered with an ErrorReply (failed),
so the rollout ends as a system failure (D); the world's state is invalid from then on: it is
never published (no frame, no ground truth of it) and every command but a ResetWorld is
answered failed until a reset succeeds.

Each process start is a new epoch (a random token): its states, ground truth and replies carry
it, and a command planned in another epoch (`MotionCommand.epoch`, from the reply to the
rollout's reset) is refused before anything moves. So a motion service restarted after a crash,
which holds its default world again, never serves the rollout it did not reset: sensing and the
runner see the new epoch, and the rollout ends as a system failure (D).

Tests force a blow-up with SGTM_TEST_BLOWUP=N[:V]: at the Nth command (the ResetWorlds
counted), V m/s (default 1e12, past MuJoCo's own limit) are added to every cable velocity at
the next physics step.
"""

from __future__ import annotations

import argparse
import logging
import os
import secrets
import threading
import time
import zlib

import msgspec
import numpy as np

from schemas import Array
from schemas import messages as m
from services.bus import Bus, run_service

log = logging.getLogger("sgtm.motion")


def sim_state(world, seq: int, tier: int, seed: int, since_reset: int, epoch: str, cable=None) -> m.SimState:
    """The world's state as sensing renders it: the scene's look (render seed) a pure function of
    the world seed and the states since the reset, not of `seq` (tests/fake_cell.py's world too)."""
    cable = world.cable_points() if cable is None else cable
    state = {k: Array.of(np.asarray(v)) for k, v in world.get_state().items()}
    return m.SimState(seq=seq, sim_time_s=float(world.sim_time), tier=tier, seed=seed, cable=Array.of(cable),
                      state=state, render_seed=zlib.crc32(f"{seed}:{since_reset}".encode()), epoch=epoch)


class SimMotion:
    """The mujoco backend: one World, one command at a time. An emergency stop (`motion/stop`,
    `sgtm stop`) halts a running motion within a few physics steps and every command after it
    is refused until a release; each stop and release is answered on `motion/stopped`."""

    def __init__(self, bus: Bus, tier: int, seed: int, publish_truth: bool = True):
        from services.motion.robot_state import RobotStateSource
        from services.world.world import World

        self.bus = bus
        self.publish_truth = publish_truth
        self.world = World()
        self.lock = threading.Lock()
        self.moving = False  # a command is executing
        self.stop: m.EmergencyStop | None = None  # the stop in force
        self.unconfirmed: m.EmergencyStop | None = None  # a stop that came during a motion, not yet answered
        self.robot = RobotStateSource()
        self.seq = 0  # every state published, for FrameRequest.min_state_seq
        self.since_reset = 0  # states since the last reset: the scene's look depends on it, not on seq
        self.tier, self.seed = tier, seed
        self.invalid = ""  # why the world's state is invalid (a blow-up), "" while it is valid
        self.commands = 0
        self.epoch = secrets.token_hex(6)  # this process's world: another after a restart
        self.blowup = _blowup(os.environ.get("SGTM_TEST_BLOWUP", ""))
        self.world.reset(tier, seed)
        self.publish_state()

    def publish_state(self) -> int:
        from services.world.truth import ground_truth

        self.seq += 1
        self.since_reset += 1
        w = self.world
        cable = w.cable_points()
        self.bus.publish("motion", "state", sim_state(w, self.seq, self.tier, self.seed, self.since_reset, self.epoch,
                                                      cable))
        self.bus.publish("motion", "robot", self.robot.state(w, self.seq))
        if self.publish_truth:
            truth = ground_truth(cable, seq=self.seq, sim_time_s=float(w.sim_time))
            self.bus.publish("motion", "truth", msgspec.structs.replace(truth, epoch=self.epoch))
        return self.seq

    def on_stop(self, stop: m.EmergencyStop) -> None:
        """The bus's callback (not the worker): halt now, or release."""
        with self.lock:
            if stop.release:
                self.stop, self.unconfirmed = None, None
                self.world.halt.clear()
                self._confirm(stop, halted=False, during_motion=False)
                log.warning("emergency stop released by %s", stop.sender or "?")
                return
            self.stop = stop
            self.world.halt.set()
            if self.moving:
                self.unconfirmed = stop  # answered when the motion has stopped (the worker)
            else:
                self._confirm(stop, halted=True, during_motion=False)
            log.warning("EMERGENCY STOP from %s: %s", stop.sender or "?", stop.reason or "no reason given")

    def _confirm(self, stop: m.EmergencyStop, halted: bool, during_motion: bool, detail: str = "") -> None:
        self.bus.publish("motion", "stopped", m.MotionHalted(stop_stamp_ns=stop.stamp_ns, halted_ns=time.time_ns(),
                                                             halted=halted, during_motion=during_motion,
                                                             backend="mujoco", detail=detail))

    def __call__(self, cmd: m.Message) -> m.PrimitiveResult:
        from services.motion.primitives import execute
        from services.world.world import Unstable

        tag = cmd.__struct_config__.tag
        with self.lock:
            if self.stop is not None:
                s = self.stop
                return m.PrimitiveResult(id=cmd.id, primitive=tag, status="error", state_seq=self.seq, epoch=self.epoch,
                                         reason=f"halted: emergency stop in force ({s.reason or 'no reason given'}; "
                                                f"`sgtm stop --release` releases it)")
            if cmd.epoch and cmd.epoch != self.epoch:
                return m.PrimitiveResult(id=cmd.id, primitive=tag, status="error", state_seq=self.seq, epoch=self.epoch,
                                         reason=f"restarted: this motion service (epoch {self.epoch}) started after the "
                                                f"reset the command was planned on (epoch {cmd.epoch}); that world is gone")
            if self.invalid and not isinstance(cmd, m.ResetWorld):
                raise WorldInvalid(f"the world's state is invalid since a blow-up ({self.invalid}); "
                                   f"only a ResetWorld is served")
            self.moving = True
        try:
            self.commands += 1
            if self.blowup and self.commands == self.blowup[0]:
                self.world.kick = self.blowup[1]
            if isinstance(cmd, m.ResetWorld):
                self.tier, self.seed, self.since_reset = cmd.tier, cmd.seed, 0
            result = execute(self.world, cmd)
            self.world.check_stable()  # what a command left, stepped or not
            if isinstance(cmd, m.ResetWorld) and result.status == "ok":
                self.invalid = ""
        except Unstable as e:  # nothing of this state goes out: the reply says failed (D)
            self.invalid = str(e)
            log.error("%s %s: %s; the world is invalid until a ResetWorld", cmd.id, tag, e)
            raise
        finally:
            with self.lock:
                self.moving = False
                if self.unconfirmed is not None:  # the world has stopped stepping: the arms are still
                    self._confirm(self.unconfirmed, halted=True, during_motion=True, detail=f"{tag} halted")
                    self.unconfirmed = None
        log.info("%s %s: %s %.2f s%s", cmd.id, result.primitive, result.status, result.robot_time_s,
                 f" ({result.reason})" if result.reason else "")
        seq = self.publish_state()  # what the arms left, halted or not
        return msgspec.structs.replace(result, state_seq=seq, epoch=self.epoch)


class WorldInvalid(RuntimeError):
    """A command to a world whose state blew up and was not reset since."""


def _blowup(spec: str) -> tuple[int, float] | None:
    """SGTM_TEST_BLOWUP's "N[:V]" as (N, V)."""
    if not spec:
        return None
    n, _, v = spec.partition(":")
    return int(n), float(v or 1e12)


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=["mujoco", "yumi"], default="mujoco")
    p.add_argument("--tier", type=int, default=1, help="initial world (mujoco), until a ResetWorld")
    p.add_argument("--seed", type=int, default=1_000_000)
    p.add_argument("--no-truth", action="store_true",
                   help="publish no ground truth, as a real cell cannot: rollouts report knots and untangled as unknown")
    p.add_argument("--controller", default="http://192.168.125.1",
                   help="yumi: the controller's RWS address (SGTM_RWS_USER / SGTM_RWS_PASSWORD: its login)")
    p.add_argument("--rws-timeout", type=float, default=2.0, help="yumi: seconds an RWS call may take (then retried)")
    p.add_argument("--confirm-reset", choices=["stdin", "bus", "auto"], default="stdin",
                   help="yumi: after a ResetWorld's homing, wait for an operator's Enter on this terminal (stdin), "
                        "or for `sgtm run`'s prompt to be answered (bus), or not (auto: fakes, tests)")


def make_handler(args, bus: Bus):
    if args.backend == "yumi":
        from services.motion.yumi_backend import BusConfirm, YumiMotion, auto_confirm, stdin_confirm
        from services.robot.rws import Controller

        user, password = os.environ.get("SGTM_RWS_USER"), os.environ.get("SGTM_RWS_PASSWORD")
        ctl, stopper = (Controller(args.controller, user, password, timeout_s=args.rws_timeout) for _ in range(2))
        confirm = {"auto": auto_confirm, "stdin": stdin_confirm}.get(args.confirm_reset) or BusConfirm(bus)
        motion = YumiMotion(bus, ctl, stopper, confirm)
        bus.subscribe_typed("motion", "stop", motion.on_stop)
        return motion
    motion = SimMotion(bus, args.tier, args.seed, publish_truth=not args.no_truth)
    bus.subscribe_typed("motion", "stop", motion.on_stop)
    return motion


def main(argv: list[str] | None = None) -> int:
    return run_service("motion", make_handler, description=__doc__, add_args=add_args, argv=argv)
