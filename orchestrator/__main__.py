"""`python -m orchestrator`: the policy as a service of its cell.

A RunRollout request on `orchestrator/req` runs one rollout (reset, then the policy's steps
over sensing, detection, tracing, cage-pinch and motion) and is answered with a RolloutReport
on `orchestrator/rep`. Every step's decision goes out on `orchestrator/decision` and the
rollout's progress on `orchestrator/status`. `sgtm run` and `sgtm bench` are its clients.
"""

from __future__ import annotations

import sys

from schemas import messages as m
from services.bus import run_service


def add_args(p) -> None:
    p.add_argument("--retries", type=int, default=2, help="tries after the first of a call that gets no answer (default 2)")
    p.add_argument("--revive-s", type=float, default=20.0,
                   help="seconds to wait for a service that is gone to come back before a retry (default 20)")


def make_handler(args, bus):
    from orchestrator.rollout import run_rollout

    def handle(req: m.RunRollout) -> m.RolloutReport:
        return run_rollout(bus, req, retries=args.retries, revive_s=args.revive_s)

    return handle


if __name__ == "__main__":
    sys.exit(run_service("orchestrator", make_handler, description=__doc__, add_args=add_args, prog="python -m orchestrator"))
