"""The echo service the bus tests call, as a real process on the test's router."""

from __future__ import annotations

import pytest

from services.bus import Bus
from tests.conftest import PY, spawn, stop


@pytest.fixture
def echo_process(router):
    """A bus client of cell "t" and the echo service's process; the process must exit cleanly."""
    p = spawn([PY, "-m", "tests.echo_service", "--cell", "t"], endpoint=router)
    bus = Bus(router, cell="t", name="caller")
    try:
        bus.wait_for(["echo"], timeout=20)
        yield bus, p
    finally:
        bus.close()
        out = stop(p)
        assert p.returncode == 0, out


@pytest.fixture
def echo(echo_process):
    return echo_process[0]
