"""The command line starts light: building the parser imports no torch, MuJoCo or OpenCV (each
verb imports what it needs when it runs), and `sgtm --version` names the installed version."""

from __future__ import annotations

import json

import pytest
import subprocess

from tests.conftest import PY, REPO

HEAVY = ("torch", "mujoco", "cv2")


def test_building_the_parser_imports_no_torch_mujoco_or_cv2():
    code = ("import json, sys\n"
            "from sgtm.cli import build_parser\n"
            "p = build_parser()\n"
            "for argv in (['run'], ['bench', '--out', 'x'], ['train', 'detection', '--data', 'd'], ['eval', 'perception'],\n"
            "             ['datagen', '--out', 'x'], ['world', 'sample', '--tier', '1', '--seed', '1'], ['replay', 'info', 'f'], ['up']):\n"
            "    p.parse_args(argv)\n"
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n")
    out = subprocess.run([PY, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    loaded = set(json.loads(out.stdout))
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_help_lists_every_verb_and_version_is_the_packages():
    from importlib import metadata

    out = subprocess.run([PY, "-m", "sgtm", "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for verb in ("bus", "record", "up", "run", "bench", "replay", "world", "datagen", "train", "eval"):
        assert f"    {verb} " in out.stdout, verb
    v = subprocess.run([PY, "-m", "sgtm", "--version"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert v.returncode == 0 and v.stdout.strip() == f"sgtm {metadata.version('sgtm')}"


def test_the_trainers_defaults_are_the_shipped_weights():
    from services.cagepinch.model import WEIGHTS as CAGEPINCH
    from services.detection.model import WEIGHTS as DETECTOR
    from services.detection.verifier import WEIGHTS as VERIFIER
    from sgtm.cli import build_parser

    p = build_parser()
    assert p.parse_args(["train", "detection", "--data", "d"]).out == str(DETECTOR)
    assert p.parse_args(["train", "verifier", "--data", "d"]).out == str(VERIFIER)
    assert p.parse_args(["train", "verifier", "--data", "d"]).detector == str(DETECTOR)
    assert p.parse_args(["train", "cagepinch", "--data", "d"]).out == str(CAGEPINCH)


def test_an_uncaught_error_is_one_line_not_a_traceback(tmp_path):
    import subprocess

    from tests.conftest import PY, REPO

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)  # a recording's magic, then nothing readable
    out = subprocess.run([PY, "-m", "sgtm", "replay", "view", str(bad), "--out", str(tmp_path / "x.rrd")], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr, out.stderr
    assert out.stderr.strip().count("\n") == 0 and out.stderr.startswith("sgtm"), out.stderr


def test_the_last_resort_names_the_error_and_how_to_see_where(monkeypatch, capsys):
    import types

    from sgtm import cli

    boom = types.ModuleType("boom")
    boom.run = lambda args: (_ for _ in ()).throw(RuntimeError("the disk is full"))
    monkeypatch.setitem(__import__("sys").modules, "boom", boom)
    monkeypatch.setitem(cli.VERBS, "world", "boom")  # a verb whose run raises
    monkeypatch.setattr(cli, "build_parser", lambda: types.SimpleNamespace(parse_args=lambda argv: types.SimpleNamespace(cmd="world")))
    assert cli.main(["world"]) == 1
    err = capsys.readouterr().err
    assert err == "sgtm world: RuntimeError: the disk is full (SGTM_TRACEBACK=1 shows where)\n"
    monkeypatch.setenv("SGTM_TRACEBACK", "1")
    with pytest.raises(RuntimeError):
        cli.main(["world"])


@pytest.mark.parametrize("argv, files, rc, says", [
    (["up", "--compose", "missing.yaml"], {}, 2, "sgtm up: missing.yaml: no such compose file"),
    (["up", "--compose", "bad.yaml"], {"bad.yaml": "services: [\n  a: {\n"}, 2, "sgtm up: bad.yaml: not valid YAML"),
    (["up"], {".env": "not a line\n"}, 2, ".env:1: want KEY=VALUE"),  # the packaged compose file: ./.env
    (["up", "--bus", "nonsense"], {}, 1, "sgtm up: BusError: bus endpoint 'nonsense'"),
    (["run", "--compose", "missing.yaml", "--bus", "tcp/127.0.0.1:{port}"], {}, 2, "sgtm run: missing.yaml: no such compose file"),
    (["bus", "--bus", "nonsense"], {}, 1, "sgtm bus: BusError: bus endpoint 'nonsense'"),
])
def test_a_command_that_fails_says_so_in_one_line_from_any_folder(tmp_path, argv, files, rc, says):
    from tests.conftest import free_port

    for name, text in files.items():
        (tmp_path / name).write_text(text)
    argv = [a.format(port=free_port()) for a in argv]
    out = subprocess.run([PY, "-m", "sgtm", *argv], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    last = out.stderr.strip().splitlines()[-1]
    assert out.returncode == rc and "Traceback" not in out.stderr and says in last, out.stderr
    if argv[0] != "run":  # `sgtm run` says first what it starts
        assert out.stderr.strip().count("\n") == 0, out.stderr
