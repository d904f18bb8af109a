"""A compose entry that comes up only when a test says so: `python -m tests.gate_service NAME FILE`
announces NAME's liveliness once FILE exists, then lives until stopped. Placed after the services
`sgtm run` needs, it holds the run's own request back until the test has done what must come first."""

from __future__ import annotations

import os
import sys
import time

from services.bus import Bus


def main(name: str, path: str) -> int:
    while not os.path.exists(path):
        time.sleep(0.05)
    with Bus(os.environ["SGTM_BUS"], cell=os.environ.get("SGTM_CELL", "default"), name=name) as bus:
        bus.announce(name)
        while True:
            time.sleep(1.0)


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
