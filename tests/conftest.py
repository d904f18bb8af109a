"""Shared fixtures: free loopback ports, a real router process, helpers to run processes."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.bus.ports import free_port  # noqa: F401 (the tests' free port)

REPO = Path(__file__).resolve().parent.parent


def load_bench(name: str):
    """The module of the script bench/NAME.py (bench/ is scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


PY = sys.executable


def spawn(args: list[str], endpoint: str | None = None, env: dict | None = None, **kw) -> subprocess.Popen:
    """A real process (never a fork of this one's Zenoh session), run from the repo root."""
    e = os.environ | {"PYTHONUNBUFFERED": "1"} | (env or {})
    if endpoint:
        e["SGTM_BUS"] = endpoint
    return subprocess.Popen(args, cwd=REPO, env=e, stdout=kw.pop("stdout", subprocess.PIPE),
                            stderr=kw.pop("stderr", subprocess.STDOUT), start_new_session=True, **kw)


def stop(p: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> str:
    """Signal a process, wait, return its output."""
    if p.poll() is None:
        p.send_signal(sig)
    try:
        out, _ = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, _ = p.communicate()
    return out.decode(errors="replace") if isinstance(out, bytes) else (out or "")


def wait_router(endpoint: str, timeout: float = 15.0) -> None:
    from services.bus import Bus

    Bus(endpoint, name="probe", connect_timeout=timeout).close()


def processes_on(endpoint: str) -> list[int]:
    """PIDs of this user's processes started on the bus `endpoint` (SGTM_BUS in their environment)."""
    pids = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and f"SGTM_BUS={endpoint}".encode() in (d / "environ").read_bytes().split(b"\0"):
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def router(endpoint):
    p = spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint])
    try:
        wait_router(endpoint)
        yield endpoint
    finally:
        stop(p)


def wait_until(pred, timeout: float = 10.0, every: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_services(bus, names: list[str], procs: list, timeout: float = 180.0) -> None:
    """Wait for liveliness, failing at once (with its output) if a service process died."""
    from services.bus import MissingServices

    deadline = time.monotonic() + timeout
    while True:
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{p.args} exited with {p.returncode}:\n{p.stdout.read().decode(errors='replace')}")
        try:
            return bus.wait_for(names, timeout=1.0)
        except MissingServices:
            if time.monotonic() > deadline:
                raise


@pytest.fixture(scope="session")
def heldout_scenes():
    """Rendered states from held-out world seeds (never trained on), two per tier, with their
    ground truth: (CameraFrame, GroundTruth, projected centre line). Tests read the truth; the
    services under test never do."""
    from services.sensing.frames import frame_message
    from services.world import truth
    from services.world.camera import Camera
    from services.world.world import World

    w = World()
    cam = Camera(w)
    out = []
    for i, (tier, seed) in enumerate([(1, 1_000_000), (2, 1_000_001), (1, 1_000_003), (3, 1_000_002), (2, 1_000_004), (3, 1_000_005)]):
        w.reset(tier, seed)
        cam.use_rig(seed)
        P = w.cable_points()
        gt = truth.ground_truth(P, project=cam.project, image_size=(cam.width, cam.height))
        f = cam.render(seed=seed, world_seed=seed)
        out.append((frame_message(i, f.rgb, f.depth, f.intrinsics, f.world_from_camera, "test"), gt, cam.project(P)))
    cam.close()
    return out
