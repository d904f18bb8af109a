"""The install outside this checkout: the Dockerfile and .dockerignore checked statically (no
container engine runs here or in CI: nothing here builds the image), the compose file's
recordings on a volume, the licence, and (slow) a wheel built, installed without its
dependencies into a fresh environment that has them, and run from elsewhere."""
from __future__ import annotations

import fnmatch
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path, PurePosixPath

import pytest
import yaml

from tests.conftest import REPO, free_port, processes_on

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def dockerfile() -> list[str]:
    """The Dockerfile's instructions, one a line (continuations joined, comments dropped)."""
    text = re.sub(r"\\\n\s*", " ", (REPO / "Dockerfile").read_text())
    return [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]


def pin(name: str) -> str:
    return next(d for d in PYPROJECT["project"]["dependencies"] if re.match(rf"{name}==", d))


def test_the_dockerfile_installs_cpu_torch_then_the_dependencies_then_the_source_and_runs_unprivileged():
    lines = dockerfile()
    assert lines[0].startswith("FROM python:3.11"), lines[0]  # pyproject: requires-python >=3.11,<3.12
    copy_all = next(i for i, ln in enumerate(lines) if re.fullmatch(r"COPY \. \.?/?", ln))
    # torch at pyproject's pin, from PyTorch's CPU index alone (PyPI's is the CUDA build)
    torch_step = next(i for i, ln in enumerate(lines) if pin("torch") in ln.split())
    assert "--index-url https://download.pytorch.org/whl/cpu" in lines[torch_step], lines[torch_step]
    assert not any("--extra-index-url" in ln for ln in lines)
    # every other dependency from pyproject.toml alone, copied before the rest of the source
    deps = next(i for i, ln in enumerate(lines) if re.search(r"pip install .*-r /tmp/requirements\.txt", ln))
    before = [ln for ln in lines[:copy_all] if ln.startswith(("COPY", "ADD"))]
    assert before == ["COPY pyproject.toml ./"] and torch_step < deps < copy_all
    assert "['project']['dependencies']" in lines[deps]
    assert any(re.search(r"pip install .*--no-deps \.", ln) for ln in lines[copy_all:])
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert users and users[-1] not in ("root", "0") and f"useradd --create-home --uid 1000 {users[-1]}" in " ".join(lines)


def dockerignored(path: str, patterns: list[str]) -> bool:
    """Whether a .dockerignore excludes `path`, near enough to Docker's rules (a pattern matches
    from the context's root, `**/` any depth, a folder excludes what it holds); fnmatch's `*`
    also crosses `/`, so this errs on the side of excluding."""
    parts = PurePosixPath(path).parts
    prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
    for p in patterns:
        p = p.rstrip("/")
        if p.startswith("**/"):
            if any(fnmatch.fnmatch(part, p[3:]) for part in parts):
                return True
        elif any(fnmatch.fnmatch(pre, p) for pre in prefixes):
            return True
    return False


def test_dockerignore_keeps_out_environments_recordings_data_history_and_caches_and_nothing_the_image_needs():
    patterns = [ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    for kept_out in (".venv/bin/python", "runs/x.mcap", "data/train/labels.jsonl", ".git/HEAD", "services/__pycache__/x.pyc",
                     ".pytest_cache/v", ".ruff_cache/x", "build/lib/sgtm/cli.py", "sgtm.egg-info/PKG-INFO"):
        assert dockerignored(kept_out, patterns), kept_out
    # whatever git ignores stays out of the image too
    for ln in (REPO / ".gitignore").read_text().splitlines():
        if ln.strip() and not ln.startswith("#"):
            assert dockerignored(ln.strip().strip("/") + "/x", patterns), ln
    # and what `pip install .` builds from is in
    needed = ["pyproject.toml", "README.md", "LICENSE", "sgtm/data/compose.yaml",
              *(str(p.relative_to(REPO)) for p in REPO.glob("services/*/weights/*.safetensors"))]
    needed += [str(p.relative_to(REPO)) for pkg in ("sgtm", "services", "schemas", "orchestrator", "replay")
               for p in (REPO / pkg).rglob("*.py") if "__pycache__" not in p.parts]
    assert not [p for p in needed if dockerignored(p, patterns)]


def test_the_compose_file_records_to_a_volume():
    doc = yaml.safe_load((REPO / "compose.yaml").read_text())
    assert "runs" in doc["volumes"]
    (mount,) = doc["services"]["recorder"]["volumes"]
    volume, target = mount.split(":")[:2]
    assert volume == "runs"
    # the recorder's default file lands under that mount: WORKDIR + runs/ is the volume's target
    out = doc["services"]["recorder"]["command"]
    default = re.fullmatch(r"\$\{SGTM_RECORD:-(.+)\}", out[out.index("--out") + 1]).group(1)
    workdir = next(ln.split()[1] for ln in reversed(dockerfile()) if ln.startswith("WORKDIR "))
    assert PurePosixPath(workdir, default).parent == PurePosixPath(target)
    assert any(ln.startswith("VOLUME") and target in ln for ln in dockerfile())


def test_the_licence_file_is_the_one_pyproject_names():
    assert PYPROJECT["project"]["license"]["text"] == "MIT"
    text = (REPO / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Permission is hereby granted, free of charge" in text


def copy_of_the_source(dst: Path) -> Path:
    """The tracked source without build outputs: setuptools builds in place, and a stale
    build/lib would slip files long removed from the tree into the wheel."""
    top = {".git", ".venv", "build", "dist", "runs", "data", "out", ".gl", ".whl"}
    anywhere = shutil.ignore_patterns("*.egg-info", "__pycache__", ".*_cache")

    def junk(folder: str, names: list[str]) -> set[str]:
        return set(anywhere(folder, names)) | (top & set(names) if Path(folder) == REPO else set())

    return Path(shutil.copytree(REPO, dst, ignore=junk))


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A venv with only the wheel installed (--no-deps); the dependencies are this environment's
    site-packages as a plain path (its .pth files, the editable install of this checkout among
    them, are not processed)."""
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(dist),
                    str(copy_of_the_source(tmp / "src"))], check=True, capture_output=True, timeout=600)
    (wheel,) = dist.glob("sgtm-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True, timeout=300)
    # after the install: with the dependencies in view, pip would take this checkout's editable
    # install for sgtm already installed
    deps = next(p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir())
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "deps.pth").write_text(deps + "\n")
    assert (venv / "bin" / "sgtm").is_file() and (Path(site) / "sgtm" / "data" / "compose.yaml").is_file()
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    env = {"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return venv, Path(site), elsewhere, env


def sgtm(installed, *args, timeout=120, **kw) -> subprocess.CompletedProcess:
    venv, _, elsewhere, env = installed
    return subprocess.run([str(venv / "bin" / "sgtm"), *args], cwd=elsewhere, capture_output=True, text=True,
                          env=env | kw.pop("env", {}), timeout=timeout, **kw)


@pytest.mark.slow
def test_a_wheel_installed_elsewhere_has_what_the_services_load_and_answers_its_commands(installed):
    from importlib import metadata

    venv, site, elsewhere, env = installed
    v = sgtm(installed, "--version")
    assert v.returncode == 0 and v.stdout.strip() == f"sgtm {metadata.version('sgtm')}", v.stderr
    h = sgtm(installed, "up", "--help")
    assert h.returncode == 0 and "--compose" in h.stdout, h.stderr
    # the packages, the packaged compose file and the weights come from the install, not this
    # checkout, and the weights load
    code = ("import schemas, services, orchestrator, replay, sgtm.launcher as l\n"
            "from services.detection import model as d, verifier as v\n"
            "from services.cagepinch import model as c\n"
            "d.load(); v.Verifier(); c.load()\n"
            "print(l.default_compose_file())\n"
            "for m in (schemas, services, orchestrator, replay, d, v, c): print(m.__file__)\n")
    out = subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=elsewhere, capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    compose, *files = out.stdout.split()
    assert Path(compose) == site / "sgtm" / "data" / "compose.yaml" and Path(compose).read_text() == (REPO / "compose.yaml").read_text()
    assert all(Path(f).is_relative_to(site) for f in files), files
    bad = sgtm(installed, "replay", "info", "missing.mcap")
    assert bad.returncode != 0 and "Traceback" not in bad.stderr, bad.stderr
    bad = sgtm(installed, "run", "--compose", "missing.yaml", "--bus", f"tcp/127.0.0.1:{free_port()}")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "missing.yaml: no such compose file" in bad.stderr, bad.stderr


@pytest.mark.slow
def test_sgtm_up_from_elsewhere_runs_the_packaged_compose_file_and_records_there(installed):
    """From a folder with no compose.yaml: the packaged one, its services run from the install
    in that folder, `.env` there read, the recording under its runs/."""
    _, site, elsewhere, env = installed
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    (elsewhere / ".env").write_text(f"SGTM_BUS={endpoint}\nSGTM_CELL=elsewhere\n")
    p = subprocess.Popen([str(installed[0] / "bin" / "sgtm"), "up", "--wait", "240"], cwd=elsewhere, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines = []
    try:
        deadline = time.monotonic() + 600
        for line in p.stdout:
            lines.append(line)
            if "services alive" in line or time.monotonic() > deadline:
                break
    finally:
        os.killpg(p.pid, signal.SIGINT)
        try:
            lines.append(p.communicate(timeout=120)[0])
        finally:  # whatever it left behind goes (its services carry the bus in their environment)
            p.kill()
            for pid in processes_on(endpoint):
                os.kill(pid, signal.SIGKILL)
    log = "".join(lines)
    assert "8 services alive" in log, log[-3000:]
    assert f"compose {site / 'sgtm' / 'data' / 'compose.yaml'}, bus {endpoint}, cell elsewhere" in log, log[:2000]
    assert p.returncode == 0, log[-3000:]
    assert [f.name for f in (elsewhere / "runs").glob("*.mcap")], log[-3000:]
