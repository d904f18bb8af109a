"""The `sgtm` command line. Each subcommand imports only what it needs, so `sgtm replay`
does not load torch or MuJoCo."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    from replay import commands as replay_commands

    p = argparse.ArgumentParser(prog="sgtm", description="SGTM 2.0 cable untangling: services on a Zenoh bus, recorded to MCAP.")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    pb = sub.add_parser("bus", help="run the Zenoh router of the bus", add_help=False)
    pb.add_argument("rest", nargs=argparse.REMAINDER)

    pr = sub.add_parser("record", help="record bus messages to MCAP", add_help=False)
    pr.add_argument("rest", nargs=argparse.REMAINDER)

    pu = sub.add_parser("up", help="start every service of compose.yaml, recording on")
    pu.add_argument("--compose", default=None, help="compose file (default: ./compose.yaml, else the project's)")
    pu.add_argument("--record", default=None, help="MCAP file to record to (default: a new file under runs/)")
    pu.add_argument("--bus", default=None, help="Zenoh endpoint (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    pu.add_argument("--cell", default=None, help="robot cell (default: $SGTM_CELL or 'default')")
    pu.add_argument("--wait", type=float, default=60.0, help="seconds to wait for each service's liveliness")

    replay_commands.add_parser(sub)
    from services.world import cli as world_cli

    world_cli.add_parser(sub)
    from services.world import datagen

    datagen.add_parser(sub)
    pt = sub.add_parser("train", help="train the perception networks on sgtm datagen frames")
    ts = pt.add_subparsers(dest="train_what", required=True)
    from services.detection import train as train_detection

    train_detection.add_args(ts.add_parser("detection", help="the endpoint and knot detector"))
    from services.detection import train_verifier

    train_verifier.add_args(ts.add_parser("verifier", help="the knot verifier: a second look at each knot box"))
    from services.cagepinch import train as train_cagepinch

    train_cagepinch.add_args(ts.add_parser("cagepinch", help="the cage-pinch ensemble"))
    from orchestrator import eval_perception

    eval_perception.add_parser(sub)
    from orchestrator import run_cli

    run_cli.add_parser(sub)
    from orchestrator import bench

    bench.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # commands that are whole programs of their own get their arguments untouched
    if argv[:1] == ["bus"]:
        from services.router.__main__ import main as router_main

        return router_main(argv[1:])
    if argv[:1] == ["record"]:
        from services.recorder.__main__ import main as recorder_main

        return recorder_main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.cmd == "up":
        from orchestrator.launcher import up_main

        return up_main(args)
    if args.cmd == "replay":
        from replay import commands as replay_commands

        return replay_commands.run(args)
    if args.cmd == "world":
        from services.world import cli as world_cli

        return world_cli.run(args)
    if args.cmd == "datagen":
        from services.world import datagen

        return datagen.run(args)
    if args.cmd == "train" and args.train_what == "detection":
        from services.detection import train as train_detection

        return train_detection.run(args)
    if args.cmd == "train" and args.train_what == "verifier":
        from services.detection import train_verifier

        return train_verifier.run(args)
    if args.cmd == "train" and args.train_what == "cagepinch":
        from services.cagepinch import train as train_cagepinch

        return train_cagepinch.run(args)
    if args.cmd == "eval" and args.eval_what == "perception":
        from orchestrator import eval_perception

        return eval_perception.run(args)
    if args.cmd == "run":
        from orchestrator import run_cli

        return run_cli.run(args)
    if args.cmd == "bench":
        from orchestrator import bench

        return bench.run(args)
    raise AssertionError(args.cmd)


if __name__ == "__main__":
    sys.exit(main())
