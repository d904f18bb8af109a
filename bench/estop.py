"""Emergency stop latency on the sim motion service: from `sgtm stop`'s publish to the halted
state (the motion service's `MotionHalted.halted_ns` minus the stop's stamp, one clock).

    python bench/estop.py [--stops 20] [--seed 1000000] [--backend mujoco|yumi]

Starts a router and a motion service (subprocesses) on loopback; for each stop, resets the
world (tier 1, seeds from --seed), starts a Reidemeister move and stops it at a random moment
(0.2-2 s of wall time into it), then releases; and as many stops with no motion running.
Prints median, 90th percentile and maximum per case, beside the issue's 100 ms target.

`--backend yumi`: the motion service drives the fake controller (tests/fake_rws.py, in this
process, its moves taking their time in wall time); each stop interrupts an exposure, and the
figure is from the stop's publish to the moment the fake received the RWS stop request (the
real controller's own braking comes after it, and is ABB's), beside the halted answer's time.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import schemas as s  # noqa: E402
from services.bus import Bus  # noqa: E402
from services.bus.ports import free_port  # noqa: E402
from services.robot.safety import FLOOR_Z  # noqa: E402
from sgtm.stop import stop  # noqa: E402

CELL = "estop-bench"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stops", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1_000_000)
    ap.add_argument("--backend", choices=["mujoco", "yumi"], default="mujoco",
                    help="yumi: the motion service on the fake controller (tests/fake_rws.py)")
    args = ap.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"MUJOCO_GL": "egl"}
    import os

    procs = [subprocess.Popen([sys.executable, "-m", "sgtm", "bus", "--bus", endpoint], cwd=REPO, env=os.environ | env)]
    time.sleep(2)
    fake = None
    motion = [sys.executable, "-m", "services.motion", "--bus", endpoint, "--cell", CELL]
    if args.backend == "yumi":
        from tests.fake_rws import FakeController

        fake = FakeController(time_scale=1.0)
        motion += ["--backend", "yumi", "--controller", fake.url, "--confirm-reset", "auto"]
    procs.append(subprocess.Popen(motion, cwd=REPO, env=os.environ | env))
    rng = np.random.default_rng(args.seed)
    moving, idle, to_rws = [], [], []
    try:
        with Bus(endpoint, cell=CELL, name="bench") as bus:
            states = []
            bus.subscribe_typed("motion", "state", states.append)
            bus.wait_for(["motion"], timeout=120)
            for i in range(args.stops):
                r = bus.call("motion", s.ResetWorld(id="", tier=1, seed=args.seed + i), timeout=300)
                if fake is None:
                    while not states or states[-1].seq < r.state_seq:
                        time.sleep(0.02)
                    P = states[-1].cable.numpy()
                    a, b = sorted((P[4], P[-5]), key=lambda p: p[0])
                    g = lambda p: (float(p[0]), float(p[1]), max(float(p[2]), FLOOR_Z))  # noqa: E731
                    cmd = s.ReidemeisterMove(id="", left_grasp=g(a), right_grasp=g(b))
                    wait = float(rng.uniform(0.2, 2.0))
                else:  # the fake has no cable: a fixed exposure, some 3 s of motion
                    cmd = s.Exposure(id="", grasp=(-0.2, 0.05, 0.01), target=(-0.3, 0.15, 0.01), epoch=r.epoch)
                    wait = float(rng.uniform(0.2, 1.5))
                done = []
                t = threading.Thread(target=lambda: done.append(bus.call("motion", cmd, timeout=300)))
                t.start()
                time.sleep(wait)
                n_rws = len(fake.stop_ns) if fake else 0
                h = stop(bus, reason="bench", wait_s=5.0)
                t.join(120)
                if h is not None:
                    (moving if h.during_motion else idle).append((h.halted_ns - h.stop_stamp_ns) / 1e6)
                    if fake is not None and len(fake.stop_ns) > n_rws:
                        to_rws.append((fake.stop_ns[n_rws] - h.stop_stamp_ns) / 1e6)
                stop(bus, release=True)
                h = stop(bus, reason="bench, idle", wait_s=5.0)
                if h is not None:
                    idle.append((h.halted_ns - h.stop_stamp_ns) / 1e6)
                stop(bus, release=True)
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(30)
        if fake is not None:
            fake.close()
    print(f"backend {args.backend}")
    print(f"{'case':<28} {'n':>3} {'median ms':>10} {'p90 ms':>8} {'max ms':>8} {'target ms':>10}")
    for name, xs in (("stop during a motion", moving), ("stop with no motion running", idle),
                     ("publish -> RWS stop request", to_rws)):
        if xs:
            print(f"{name:<28} {len(xs):>3} {statistics.median(xs):>10.1f} {float(np.percentile(xs, 90)):>8.1f} "
                  f"{max(xs):>8.1f} {100:>10}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
