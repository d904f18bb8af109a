"""`sgtm replay play` to a cell never republishes the robot's commands (motion/req, motion/stop,
and orchestrator/req, which starts a rollout) unless --force: a recording played to a live cell
must not move its arms again."""

from __future__ import annotations

import subprocess
import time

from schemas import codec, keys
from schemas import messages as m
from services.bus import Bus
from services.recorder.mcap_sink import McapSink
from tests.conftest import PY, REPO, wait_until


def _recording(path: str) -> None:
    sink = McapSink(path, metadata={"cell": "rp"})
    t = time.time_ns()
    msgs = [("motion", "req", m.ResetWorld(id="r:1", stamp_ns=t, tier=1, seed=3)),
            ("motion", "stop", m.EmergencyStop(stamp_ns=t, reason="", release=True, sender="stop")),
            ("orchestrator", "req", m.RunRollout(id="c:1", stamp_ns=t, tier=1, seed=3)),
            ("sensing", "req", m.Ping(id="p:1", stamp_ns=t))]
    for i, (service, topic, msg) in enumerate(msgs):
        sink.write(keys.key("rp", service, topic), codec.encode(msg), t + i, t + i)
    sink.close()


def _play(path: str, router: str, *extra: str) -> tuple[list[str], str]:
    got: list[str] = []
    with Bus(router, cell="rp", name="listener") as bus:
        bus.subscribe("sgtm/rp/**", lambda k, p: got.append(k))
        time.sleep(0.3)
        p = subprocess.run([PY, "-m", "sgtm", "replay", "play", path, "--bus", router, "--as-fast-as-possible", *extra],
                           capture_output=True, text=True, timeout=60, cwd=REPO)
        assert p.returncode == 0, p.stderr
        wait_until(lambda: "sgtm/rp/sensing/req" in got, 10, what="the replayed request")
        time.sleep(0.3)
    return sorted(got), p.stderr


def test_play_holds_back_robot_commands_unless_forced(tmp_path, router):
    rec = str(tmp_path / "r.mcap")
    _recording(rec)
    got, err = _play(rec, router)
    assert got == ["sgtm/rp/sensing/req"]
    assert "held back 3 robot commands" in err
    got, _ = _play(rec, router, "--force")
    assert got == ["sgtm/rp/motion/req", "sgtm/rp/motion/stop", "sgtm/rp/orchestrator/req", "sgtm/rp/sensing/req"]
