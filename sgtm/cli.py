"""The `sgtm` command line.

Each verb lives in a module with `add_parser(sub)` and `run(args)`. Building the parser imports
those modules only for their options, never torch, MuJoCo or OpenCV: a verb imports what it
needs when it runs, so `sgtm --help` and `sgtm replay info` start in well under a second.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# verb -> the module that declares its options and runs it
VERBS = {
    "up": "sgtm.launcher",
    "run": "sgtm.run",
    "stop": "sgtm.stop",
    "bench": "sgtm.bench",
    "replay": "replay.commands",
    "world": "sgtm.world_cli",
    "datagen": "sgtm.datagen",
    "train": "sgtm.train_cli",
    "eval": "sgtm.eval_perception",
    "perceive": "sgtm.perceive",
    "certs": "sgtm.certs_cli",
    "calibrate": "sgtm.calibrate_cli",
}
# whole programs of their own, handed their arguments untouched
PROGRAMS = {
    "bus": ("services.router.service", "run the Zenoh router of the bus"),
    "record": ("services.recorder.service", "record bus messages to MCAP"),
}


def build_parser() -> argparse.ArgumentParser:
    from sgtm import __version__

    p = argparse.ArgumentParser(prog="sgtm", description="SGTM 2.0 cable untangling: services on a Zenoh bus, recorded to MCAP.")
    p.add_argument("--version", action="version", version=f"sgtm {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    for name, (_, help_text) in PROGRAMS.items():
        sub.add_parser(name, help=help_text, add_help=False).add_argument("rest", nargs=argparse.REMAINDER)
    for module in dict.fromkeys(VERBS.values()):
        importlib.import_module(module).add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Every uncaught error is one line on stderr and exit 1 (SGTM_TRACEBACK=1 shows the
    traceback): a user sees what went wrong, not where in the code."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv[:1] and argv[0] in PROGRAMS:
            return importlib.import_module(PROGRAMS[argv[0]][0]).main(argv[1:])
        args = build_parser().parse_args(argv)
        return importlib.import_module(VERBS[args.cmd]).run(args)
    except KeyboardInterrupt:
        print("sgtm: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 (the last resort: one line, not a traceback)
        if os.environ.get("SGTM_TRACEBACK"):
            raise
        where = f"sgtm {argv[0]}" if argv else "sgtm"
        message = " ".join(str(e).split())  # one line, whatever the message held (a YAML error's marks, a log tail)
        print(f"{where}: {type(e).__name__}: {message} (SGTM_TRACEBACK=1 shows where)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
