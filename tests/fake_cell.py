"""The simulated cell behind the fake YuMi controller, closing the loop for the yumi backend:

    python -m tests.fake_cell --port PORT [--bus EP] [--cell NAME]

A fake controller (tests/fake_rws.py) on 127.0.0.1:PORT whose executed programs move the
simulation's grippers in a World (services/world/world.py: the cable, the table), so that the
YuMi motion backend's programs act on a cable the simulated camera sees:
  - each MoveAbsJ point moves the world's gripper of that arm in a straight line to the YuMi
    model's tool point of the point's joints (forward kinematics), at the point's own speed;
  - the SmartGripper's pinch, cage and open close or open the world's jaws where the tool is;
  - after each program the world's state is published on `motion/state` (a SimState), which
    `python -m services.sensing --source mujoco --live` renders at each request, as a real
    camera captures the cell as it is;
  - it is the operator too: a ResetPending (the yumi backend's reset, `--confirm-reset bus`)
    lays the cable out as the world of (tier, seed), publishes it, and confirms.
No ground truth is published: as on the real cell, the runner reports knots as unknown.
"""
from __future__ import annotations

import argparse
import logging
import secrets
import signal
import threading

import numpy as np

from schemas import messages as m
from tests.fake_rws import FakeController

log = logging.getLogger("sgtm.fake_cell")


class WorldController(FakeController):
    """A FakeController whose programs act on a simulated World, publishing its state."""

    def __init__(self, bus, port: int = 0, tier: int = 1, seed: int = 1_000_000):
        from services.world.world import World

        super().__init__(port=port)
        self.bus = bus
        self.world = World()
        self.lock = threading.Lock()
        self.seq = self.since_reset = 0
        self.epoch = secrets.token_hex(6)
        self.grasps: list[tuple[int, str, bool, str]] = []  # (arm, mode, closed on cable, why not)
        self.reset_ids: set[str] = set()
        self._lay(tier, seed)
        bus.subscribe_typed("motion", "reset_pending", self._on_reset)

    # --- the world follows the controller ------------------------------------------------
    def _move(self, ops: dict) -> bool:
        before = {a: self.tool(a) for a in ops}
        if not super()._move(ops):
            return False
        goal = {a: self.tool(a) for a in ops}
        dist = max(float(np.linalg.norm(goal[a] - before[a])) for a in ops)
        T = max(op[3] for op in ops.values())
        if dist > 1e-6:
            with self.lock:
                self.world.move_arms(goal, speed=max(dist / max(T, 1e-3), 1e-3), check=False)
        return True

    def _grip(self, arm: int, mode: str) -> None:
        super()._grip(arm, mode)
        with self.lock:
            w, at = self.world, self.tool(arm)
            if mode == "open":
                if w.grip_state(arm)["mode"] != "open":
                    w.release(arm)
                return
            g = (w.pinch if mode == "pinch" else w.cage)(arm, at, approach=False, check=False)
        self.grasps.append((arm, mode, bool(g.success), g.reason))
        log.info("%s %s at %s: %s", ("left", "right")[arm], mode, np.round(at, 3).tolist(),
                 "on cable" if g.success else g.reason)

    def _program_ended(self) -> None:
        self.publish_state()

    # --- the operator --------------------------------------------------------------------
    def _on_reset(self, p: m.ResetPending) -> None:
        if p.id in self.reset_ids:  # repeated until answered
            return
        self.reset_ids.add(p.id)
        self._lay(p.tier, p.seed)
        self.bus.publish("motion", "reset_confirm", m.ResetConfirmed(id=p.id, confirmed=True, sender="fake-cell operator"))

    def _lay(self, tier: int, seed: int) -> None:
        """The cable of (tier, seed) laid out, the world's grippers where the arms are."""
        with self.lock:
            self.world.reset(tier, seed)
            self.tier, self.seed, self.since_reset = tier, seed, 0
            self.world.move_arms({a: self.tool(a) for a in (0, 1)}, speed=0.5, check=False)
        self.publish_state()
        log.info("cable laid out: tier %d, seed %d", tier, seed)

    def publish_state(self) -> None:
        from services.motion.service import sim_state

        with self.lock:
            self.seq += 1
            self.since_reset += 1
            msg = sim_state(self.world, self.seq, self.tier, self.seed, self.since_reset, self.epoch)
        self.bus.publish("motion", "state", msg)


def main(argv: list[str] | None = None) -> int:
    from services.bus import Bus, add_bus_args

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, required=True, help="the fake controller's HTTP port on 127.0.0.1")
    ap.add_argument("--tier", type=int, default=1, help="the cable laid out before the first reset")
    ap.add_argument("--seed", type=int, default=1_000_000)
    add_bus_args(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s fake_cell: %(message)s")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with Bus(args.bus, cell=args.cell, name="fakecell") as bus:
        ctl = WorldController(bus, args.port, args.tier, args.seed)
        bus.announce("fakecell")
        log.info("fake controller at %s, world of tier %d seed %d", ctl.url, args.tier, args.seed)
        stop.wait()
        ctl.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
