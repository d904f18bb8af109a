"""A test service on the real bus helper: answers ResetWorld with a PrimitiveResult.

seed < 0 makes the handler raise (an error reply); tier == 99 makes it slow (a timeout).
"""

from __future__ import annotations

import sys
import time
from typing import Union

import schemas as s
from services.bus import run_service


def handler(req: s.ResetWorld) -> s.PrimitiveResult:
    if req.seed < 0:
        raise ValueError(f"negative seed {req.seed}")
    if req.tier == 99:
        time.sleep(3.0)
    return s.PrimitiveResult(id=req.id, primitive="ResetWorld/1", status="ok", robot_time_s=float(req.seed))


if __name__ == "__main__":
    sys.exit(run_service("echo", lambda args, bus: handler, description="test echo service",
                         request_type=Union[s.ResetWorld, s.Ping]))
