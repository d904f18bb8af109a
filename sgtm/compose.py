"""Reads compose.yaml (the docker compose format) into the entries the launcher starts."""

from __future__ import annotations

import os
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

RESTART_POLICIES = ("no", "always", "unless-stopped", "on-failure")
DEFAULT_PROFILES = ("sim",)  # `sgtm up` without --profile: the simulated cell


class ComposeError(ValueError):
    pass


@dataclass
class Entry:
    name: str
    command: list[str]
    environment: dict[str, str] = field(default_factory=dict)
    depends_on: list[str] = field(default_factory=list)
    restart: str = "no"
    max_restarts: int | None = None  # on-failure:N
    labels: dict[str, str] = field(default_factory=dict)
    profiles: list[str] = field(default_factory=list)  # none: every profile's

    @property
    def is_router(self) -> bool:
        return self.labels.get("sgtm.role") == "router"

    @property
    def liveliness(self) -> str:
        """The service name whose liveliness token says this entry is up."""
        return self.labels.get("sgtm.service", self.name)


_VAR = re.compile(r"\$(?:\$|\{(?P<braced>[^}]*)\}|(?P<plain>[A-Za-z_][A-Za-z0-9_]*))")


def interpolate(s: str, env: Mapping[str, str]) -> str:
    """Docker compose variable syntax: $VAR, ${VAR}, ${VAR:-default}, ${VAR-default},
    ${VAR:?error}, ${VAR?error}, and $$ for a literal $."""

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        expr = m.group("braced") if m.group("braced") is not None else m.group("plain")
        op = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])(.*))?$", expr, re.S)
        if not op:
            raise ComposeError(f"bad variable expression ${{{expr}}}")
        name, kind, arg = op.group(1), op.group(2), op.group(3) or ""
        val = env.get(name)
        unset_or_empty = val is None or val == ""
        if kind == ":-":
            return arg if unset_or_empty else val
        if kind == "-":
            return arg if val is None else val
        if kind == ":?" and unset_or_empty or kind == "?" and val is None:
            raise ComposeError(f"required variable {name} is not set: {arg}")
        return val or ""

    return _VAR.sub(sub, s)


def _interp(obj: Any, env: Mapping[str, str]) -> Any:
    if isinstance(obj, str):
        return interpolate(obj, env)
    if isinstance(obj, list):
        return [_interp(x, env) for x in obj]
    if isinstance(obj, dict):
        return {k: _interp(v, env) for k, v in obj.items()}
    return obj


def _as_dict(v: Any, what: str) -> dict[str, str]:
    """compose allows a map or a list of KEY=VALUE for environment and labels."""
    if v is None:
        return {}
    if isinstance(v, dict):
        return {str(k): "" if x is None else str(x) for k, x in v.items()}
    if isinstance(v, list):
        out = {}
        for item in v:
            k, _, x = str(item).partition("=")
            out[k] = x
        return out
    raise ComposeError(f"{what} must be a map or a list of KEY=VALUE")


def read_dotenv(path: str | Path) -> dict[str, str]:
    """A `.env` file as docker compose reads it: KEY=VALUE lines, `#` comments, an optional
    `export `, values optionally in single or double quotes."""
    out: dict[str, str] = {}
    p = Path(path)
    if not p.is_file():
        return out
    for n, line in enumerate(p.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("export "):
            line = line[len("export "):].lstrip()
        k, sep, v = line.partition("=")
        k, v = k.strip(), v.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
            raise ComposeError(f"{p}:{n}: want KEY=VALUE, got {line!r}")
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
            v = v[1:-1]
        elif " #" in v:
            v = v.split(" #", 1)[0].rstrip()
        out[k] = v
    return out


def compose_env(project: str | Path, given: Mapping[str, str], shell: Mapping[str, str] | None = None) -> dict[str, str]:
    """The variables a compose file is interpolated with, as docker compose takes them: what
    sgtm was told on its command line (`given`) first, then the shell's environment, then the
    `.env` of the project directory (beside the compose file); the file's own
    `${VAR:-default}`s fill in the rest."""
    shell = os.environ if shell is None else shell
    return read_dotenv(Path(project) / ".env") | dict(shell) | dict(given)


def load(path: str | Path, env: Mapping[str, str]) -> list[Entry]:
    """Parse and interpolate the compose file; entries in file order."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ComposeError(f"{path}: no such compose file") from None
    except yaml.YAMLError as e:
        raise ComposeError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None
    services = (doc or {}).get("services")
    if not isinstance(services, dict) or not services:
        raise ComposeError(f"{path}: no `services:` map")
    entries = []
    for name, spec in services.items():
        spec = _interp(spec or {}, env)
        cmd = spec.get("command")
        if not cmd:
            raise ComposeError(f"{path}: service {name!r} has no command")
        command = shlex.split(cmd) if isinstance(cmd, str) else [str(c) for c in cmd]
        deps = spec.get("depends_on") or []
        deps = list(deps.keys()) if isinstance(deps, dict) else list(deps)
        restart = str(spec.get("restart", "no"))
        policy, _, n = restart.partition(":")
        if policy not in RESTART_POLICIES or (n and policy != "on-failure"):
            raise ComposeError(f"{path}: service {name!r}: restart {restart!r} is not one of {', '.join(RESTART_POLICIES)}[:N]")
        entries.append(Entry(
            name=name,
            command=command,
            environment=_as_dict(spec.get("environment"), f"{name}.environment"),
            depends_on=deps,
            restart=policy,
            max_restarts=int(n) if n else None,
            labels=_as_dict(spec.get("labels"), f"{name}.labels"),
            profiles=[str(x) for x in spec.get("profiles") or []],
        ))
    names = {e.name for e in entries}
    for e in entries:
        for d in e.depends_on:
            if d not in names:
                raise ComposeError(f"{path}: service {e.name!r} depends on unknown service {d!r}")
    return entries


def select(entries: list[Entry], profiles=None) -> list[Entry]:
    """The entries of the active `profiles` (None: DEFAULT_PROFILES, which a file need not
    have), as docker compose chooses them: those without `profiles` always, the others when one
    of theirs is active; a dependency on an entry left out is dropped (compose.yaml declares
    such ones `required: false`). A profile asked for that no entry has is an error."""
    active = set(profiles or DEFAULT_PROFILES)
    known = {e.name for e in entries}
    for p in active if profiles else ():
        if not any(p in e.profiles for e in entries):
            have = sorted({q for e in entries for q in e.profiles})
            raise ComposeError(f"no service has profile {p!r} (profiles: {', '.join(have) or 'none'})")
    out = [e for e in entries if not e.profiles or active & set(e.profiles)]
    kept = {e.name for e in out}
    for e in out:
        e.depends_on = [d for d in e.depends_on if d in kept or d not in known]
    names: dict[str, str] = {}
    for e in out:  # two entries answering for one service (motion and motion-yumi) in one cell: a mistake
        if e.liveliness in names:
            raise ComposeError(f"services {names[e.liveliness]!r} and {e.name!r} are both {e.liveliness!r} in "
                               f"profiles {', '.join(sorted(active))}")
        names[e.liveliness] = e.name
    return out


def start_order(entries: list[Entry]) -> list[Entry]:
    """Dependencies first, otherwise file order; a cycle is an error."""
    by_name = {e.name: e for e in entries}
    done: list[Entry] = []
    state: dict[str, str] = {}

    def visit(e: Entry, chain: list[str]) -> None:
        if state.get(e.name) == "done":
            return
        if state.get(e.name) == "visiting":
            raise ComposeError(f"dependency cycle: {' -> '.join(chain + [e.name])}")
        state[e.name] = "visiting"
        for d in e.depends_on:
            visit(by_name[d], chain + [e.name])
        state[e.name] = "done"
        done.append(e)

    for e in entries:
        visit(e, [])
    return done
