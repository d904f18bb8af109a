"""compose.yaml parsing: interpolation as docker compose does it, order, policies, errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from sgtm.compose import ComposeError, interpolate, load, select, start_order
from sgtm.launcher import resolve_command
from tests.conftest import REPO as REPO_ROOT


@pytest.mark.parametrize(
    "text, env, want",
    [
        ("${A}", {"A": "x"}, "x"),
        ("$A/b", {"A": "x"}, "x/b"),
        ("${A:-d}", {}, "d"),
        ("${A:-d}", {"A": ""}, "d"),
        ("${A-d}", {"A": ""}, ""),
        ("${A-d}", {}, "d"),
        ("cost $$5", {}, "cost $5"),
        ("${A:-tcp/127.0.0.1:7447}", {}, "tcp/127.0.0.1:7447"),
    ],
)
def test_interpolation(text, env, want):
    assert interpolate(text, env) == want


def test_required_variable():
    with pytest.raises(ComposeError, match="B is not set: need B"):
        interpolate("${B:?need B}", {})


def test_project_compose_file():
    entries = load(REPO_ROOT / "compose.yaml", {"SGTM_RECORD": "/tmp/x.mcap", "SGTM_BUS": "tcp/127.0.0.1:9", "SGTM_CELL": "c2"})
    assert entries[0].name == "bus" and entries[0].is_router  # the router comes first
    rec = next(e for e in entries if e.name == "recorder")
    assert rec.command == ["sgtm", "record", "--out", "/tmp/x.mcap", "--keys", "sgtm/c2/**"]  # its cell only
    assert rec.environment["SGTM_BUS"] == "tcp/127.0.0.1:9"
    assert rec.depends_on == ["bus"] and rec.restart == "on-failure"
    order = [e.name for e in start_order(entries)]
    assert order[0] == "bus" and order[-1] == "orchestrator"  # the policy once all it calls are up


def test_profiles_choose_the_simulated_or_the_real_cell():
    """`sgtm up` (profile sim) starts the simulated robot and camera; `--profile real` the YuMi
    and the camera in their place, answering as the same services, the rest unchanged."""
    env = {"SGTM_RWS_URL": "http://10.0.0.5", "SGTM_CALIBRATION": "/cal.json", "SGTM_CAMERA_SERIAL": "PhoXi-1"}
    sim = start_order(select(load(REPO_ROOT / "compose.yaml", env)))
    real = start_order(select(load(REPO_ROOT / "compose.yaml", env), ["real"]))
    assert [e.name for e in sim] == ["bus", "recorder", "motion", "sensing", "tracing", "detection", "cagepinch", "orchestrator"]
    assert [e.liveliness for e in real] == [e.liveliness for e in sim]
    by = {e.liveliness: e for e in real}
    assert by["motion"].name == "motion-yumi" and by["motion"].command[3:] == [
        "--backend", "yumi", "--controller", "http://10.0.0.5", "--confirm-reset", "bus"]
    assert by["sensing"].command[3:] == ["--source", "phoxi", "--serial", "PhoXi-1", "--cti", "", "--calibration", "/cal.json"]
    assert "SGTM_RWS_PASSWORD" in by["motion"].environment
    assert by["orchestrator"].depends_on == ["motion-yumi", "sensing-camera", "tracing", "detection", "cagepinch"]
    assert [e.name for e in sim if e.name not in ("motion", "sensing")] == \
        [e.name for e in real if e.name not in ("motion-yumi", "sensing-camera")]
    with pytest.raises(ComposeError, match="no service has profile 'rael' \\(profiles: real, sim\\)"):
        select(load(REPO_ROOT / "compose.yaml", {}), ["rael"])
    with pytest.raises(ComposeError, match="services 'motion' and 'motion-yumi' are both 'motion'"):
        select(load(REPO_ROOT / "compose.yaml", {}), ["sim", "real"])


def test_order_policies_and_errors(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("services:\n  b: {command: 'x --y \"a b\"', depends_on: {a: {condition: service_started}}, restart: 'on-failure:3'}\n"
                 "  a: {command: [x], environment: [K=V]}\n")
    es = load(f, {})
    assert [e.name for e in start_order(es)] == ["a", "b"]
    assert es[0].command == ["x", "--y", "a b"] and es[0].max_restarts == 3 and es[1].environment == {"K": "V"}
    f.write_text("services:\n  a: {command: [x], depends_on: [b]}\n  b: {command: [x], depends_on: [a]}\n")
    with pytest.raises(ComposeError, match="cycle"):
        start_order(load(f, {}))
    f.write_text("services:\n  a: {command: [x], restart: sometimes}\n")
    with pytest.raises(ComposeError, match="restart"):
        load(f, {})
    f.write_text("services:\n  a: {command: [x], depends_on: [zz]}\n")
    with pytest.raises(ComposeError, match="unknown service 'zz'"):
        load(f, {})
    with pytest.raises(ComposeError, match="no such compose file"):
        load(tmp_path / "none.yaml", {})


def test_commands_run_with_this_interpreter():
    import sys

    assert resolve_command(["sgtm", "bus"]) == [sys.executable, "-m", "sgtm", "bus"]
    assert resolve_command(["python", "-m", "x"]) == [sys.executable, "-m", "x"]
    assert resolve_command(["/bin/true"]) == ["/bin/true"]


def test_the_packaged_compose_file_is_the_top_level_one():
    from sgtm.launcher import PACKAGED_COMPOSE

    assert PACKAGED_COMPOSE.read_text() == (REPO_ROOT / "compose.yaml").read_text(), \
        "copy compose.yaml to sgtm/data/compose.yaml (it ships in the wheel)"


def test_the_compose_file_is_the_option_then_the_current_folders_then_the_packaged_one(tmp_path, monkeypatch):
    import sgtm.launcher as launcher
    from sgtm.cli import build_parser

    monkeypatch.chdir(tmp_path)  # no ./compose.yaml here
    assert launcher.default_compose_file() == launcher.PACKAGED_COMPOSE
    assert launcher.project_dir(launcher.PACKAGED_COMPOSE) == tmp_path  # the services run here, .env read here
    (tmp_path / "compose.yaml").write_text("services: {}\n")
    assert launcher.default_compose_file() == tmp_path / "compose.yaml"
    other = tmp_path / "sub" / "other.yaml"
    other.parent.mkdir()
    other.write_text((REPO_ROOT / "compose.yaml").read_text())
    assert launcher.project_dir(other) == other.parent  # beside a compose file of one's own
    args = build_parser().parse_args(["up", "--compose", str(other)])
    assert args.compose == str(other)
    # the launcher reads the file it is given and runs its services beside it
    la = launcher.Launcher(other, {"SGTM_BUS": "tcp/127.0.0.1:1", "SGTM_CELL": "c", "SGTM_RECORD": "/tmp/r.mcap"})
    assert la.cwd == str(other.parent) and la.entries[0].name == "bus"


def test_dotenv_is_read_as_docker_compose_reads_it(tmp_path):
    from sgtm.compose import read_dotenv

    (tmp_path / ".env").write_text("# the cell\nSGTM_CELL=lab\nexport MUJOCO_GL='osmesa'\nA=\"x y\"\nB=1 # one\n\n")
    assert read_dotenv(tmp_path / ".env") == {"SGTM_CELL": "lab", "MUJOCO_GL": "osmesa", "A": "x y", "B": "1"}
    assert read_dotenv(tmp_path / "none") == {}
    (tmp_path / ".env").write_text("not a line\n")
    with pytest.raises(ComposeError, match=":1: want KEY=VALUE"):
        read_dotenv(tmp_path / ".env")


def test_interpolation_takes_the_command_line_then_the_shell_then_dotenv_then_the_defaults(tmp_path, monkeypatch):
    from sgtm.compose import compose_env
    from sgtm.launcher import Launcher

    compose = tmp_path / "compose.yaml"
    compose.write_text((REPO_ROOT / "compose.yaml").read_text())
    (tmp_path / ".env").write_text("MUJOCO_GL=osmesa\nSGTM_TORCH_THREADS=2\nSGTM_CELL=from-dotenv\n")
    env = compose_env(tmp_path, {"SGTM_CELL": "given"}, shell={"MUJOCO_GL": "glx"})
    assert env["MUJOCO_GL"] == "glx" and env["SGTM_TORCH_THREADS"] == "2" and env["SGTM_CELL"] == "given"
    # the launcher's entries get them: `MUJOCO_GL=osmesa sgtm up` gives the services osmesa
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    (tmp_path / ".env").write_text("SGTM_TORCH_THREADS=2\n")
    entries = {e.name: e for e in Launcher(compose, {"SGTM_BUS": "tcp/127.0.0.1:1", "SGTM_CELL": "c"}).entries}
    assert entries["sensing"].environment["MUJOCO_GL"] == "osmesa"
    assert entries["detection"].environment["SGTM_TORCH_THREADS"] == "2"
    assert entries["motion"].environment["SGTM_CELL"] == "c"
    monkeypatch.delenv("MUJOCO_GL")
    assert {e.name: e for e in Launcher(compose, {}).entries}["sensing"].environment["MUJOCO_GL"] == "egl"  # the default


def test_the_bus_cell_and_recording_are_the_option_then_the_shell_then_dotenv_then_sgtms_defaults(tmp_path, monkeypatch):
    from sgtm.launcher import cell_variables

    for k in ("SGTM_BUS", "SGTM_CELL", "SGTM_RECORD"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.chdir(tmp_path)  # the packaged compose file: .env read here
    v = cell_variables(None, None, None, None)
    assert v["SGTM_BUS"] == "tcp/127.0.0.1:7447" and v["SGTM_CELL"] == "default"
    assert Path(v["SGTM_RECORD"]).parent == tmp_path / "runs" and v["SGTM_RECORD"].endswith(".mcap")
    (tmp_path / ".env").write_text("SGTM_BUS=tcp/127.0.0.1:7500\nSGTM_CELL=lab\nSGTM_RECORD=rec/a.mcap\n")
    assert cell_variables(None, None, None, None) == {"SGTM_BUS": "tcp/127.0.0.1:7500", "SGTM_CELL": "lab",
                                                      "SGTM_RECORD": str(tmp_path / "rec" / "a.mcap")}
    monkeypatch.setenv("SGTM_CELL", "shell")
    assert cell_variables(None, None, None, None)["SGTM_CELL"] == "shell"
    assert cell_variables(None, "tcp/127.0.0.1:9", "opt", "/x/b.mcap") == {"SGTM_BUS": "tcp/127.0.0.1:9", "SGTM_CELL": "opt",
                                                                          "SGTM_RECORD": "/x/b.mcap"}
    # a compose file of one's own: the .env beside it, not the current folder's
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "c.yaml").write_text("services: {}\n")
    (tmp_path / "p" / ".env").write_text("SGTM_BUS=tcp/127.0.0.1:7600\n")
    assert cell_variables(tmp_path / "p" / "c.yaml", None, None, None)["SGTM_BUS"] == "tcp/127.0.0.1:7600"


def test_ctrl_c_while_the_launcher_says_a_line_does_not_hang_it(tmp_path):
    """The signal handler says "stopping" on the main thread, which may be saying a line just
    then (as right after "services alive"): the lock on the output must let it."""
    import subprocess

    from tests.conftest import PY, REPO

    (tmp_path / "c.yaml").write_text("services:\n  a: {command: [x]}\n")
    code = ("import signal, sys\n"
            "from sgtm.launcher import Launcher\n"
            "class Out:\n"
            "    sent = False\n"
            "    def write(self, s):\n"
            "        sys.stdout.write(s)\n"
            "        if not Out.sent:\n"
            "            Out.sent = True\n"
            "            signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of a line\n"
            "    def flush(self):\n"
            "        sys.stdout.flush()\n"
            f"la = Launcher({str(tmp_path / 'c.yaml')!r}, {{}}, out=Out())\n"
            "la.install_signal_handlers()\n"
            "la.say('a', 'a line')\n"
            "print('stopping' if la.stopping.is_set() else 'not stopping')\n")
    out = subprocess.run([PY, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["a | a line", "sgtm up | SIGINT: stopping all services", "stopping"], out.stdout


def test_a_stop_while_a_service_starts_stops_everything_at_once(tmp_path):
    """SIGTERM to `sgtm up` while it waits for a service's liveliness (one that never comes)
    stops every process it started within seconds, not once that wait runs out."""
    import signal
    import subprocess
    import threading
    import time

    from tests.conftest import PY, REPO, free_port, wait_until

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "c.yaml").write_text(
        "services:\n  bus: {command: [sgtm, bus], labels: {sgtm.role: router}}\n"
        "  slow: {command: [python, -c, 'import time; time.sleep(120)'], depends_on: [bus]}\n")
    p = subprocess.Popen([PY, "-m", "sgtm", "up", "--compose", str(tmp_path / "c.yaml"), "--bus", endpoint,
                          "--record", str(tmp_path / "r.mcap"), "--wait", "120"], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True).start()
    wait_until(lambda: any("slow" in ln and "started (pid" in ln for ln in lines), 60, what="the slow entry started")
    pid = int(next(ln for ln in lines if "slow" in ln and "started (pid" in ln).split("pid ")[1].split(")")[0])
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == 130
    took = time.monotonic() - t0
    time.sleep(0.2)
    assert took < 15 and not _alive(pid), (took, "".join(lines))


def _alive(pid: int) -> bool:
    """Whether the process runs (a zombie awaiting its parent's wait does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] not in ("Z", "X")
    except FileNotFoundError:
        return False
