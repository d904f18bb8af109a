"""`sgtm bench --tiers 1,2,3 --rollouts N --policies sgtm2,sgtm2-u [--jobs J | --cells C,...] --out DIR`: the
paper's Table I in the simulated world.

Runs every (tier, seed, policy) rollout, seeds from `--seed` (default 1,000,000: never trained
on), the same seeds for every policy. `--jobs J` cells run in parallel on one bus of the
benchmark's own, each with its own key prefix (`bench-<j>`) and its own set of compose.yaml's
services and recorder (DIR/recordings/bench-<j>.mcap; logs in DIR/logs). Writes, as rollouts
finish (so nothing is lost to an interrupted run; `--resume` skips what is done):
DIR/results.json (every rollout's `sgtm run --json` result with tier, seed and policy), and at
the end DIR/table.md and DIR/table.json (Table I) and DIR/knots_over_time.png.

`--cells NAME,NAME,...` (or `--cells all`, the cells whose orchestrator holds liveliness) runs
on cells already up instead, on the router at `--bus`, perhaps on other hosts (`sgtm up --join`,
docs/hosts.md): each rollout goes to a cell that is idle, one at a time per cell. Those cells
record with their own recorders, on their own hosts (`sgtm up --record`); each result's `cell`
and `id` say which recording holds it. Everything else is as with `--jobs`.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

from schemas import messages as m
from sgtm.seeds import EVAL_SEED_START



def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="rollouts over tiers and policies: the paper's Table I")
    p.add_argument("--tiers", default="1,2,3", help="comma-separated tiers (default 1,2,3)")
    p.add_argument("--rollouts", type=int, default=12, help="rollouts per tier and policy (default 12)")
    p.add_argument("--policies", default="sgtm2,sgtm2-u", help="comma-separated policies")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=1, help="cells run in parallel (default 1; one core each)")
    where.add_argument("--cells", default=None, metavar="NAME,NAME,...|all",
                       help="run on these cells, already up on the bus at --bus (`sgtm up --join`; docs/hosts.md)")
    p.add_argument("--bus", default=None, help="with --cells: the router they joined (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=EVAL_SEED_START, help="first world seed (>= 1,000,000)")
    p.add_argument("--time-limit", type=float, default=900.0, help="robot seconds per rollout (default 900)")
    p.add_argument("--perception-charge", type=float, default=1.0, help="robot seconds per perception call")
    p.add_argument("--resume", action="store_true", help="keep DIR/results.json's rollouts, run the rest")
    p.add_argument("--compose", default=None, help="compose file of each cell's services")
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="run its router, cells and client on mutual TLS with the certificates of `sgtm certs --out DIR` "
                        "(default: $SGTM_TLS)")
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                   help="change a setting of every policy from its default (orchestrator/config.py)")
    p.add_argument("--calibration", action="store_true",
                   help="rollouts on training seeds (below 1,000,000) to tune the policy's settings, never to report")


def error_result(job: tuple[int, int, str], why: str) -> dict:
    tier, seed, policy = job
    return {"untangled": False, "done": False, "knots_over_time": [], "robot_time_s": 0.0, "wall_time_s": 0.0,
            "actions": 0, "failure_mode": "D", "tier": tier, "seed": seed, "policy": policy, "state": "error",
            "knots_initial": tier, "detail": why}


def _joined_cells(endpoint: str, arg: str) -> list[str]:
    """The cells `--cells` names on the router at `endpoint`, each running every service and a recorder."""
    from sgtm.cells import probe, resolve
    from sgtm.stack import NEEDED

    with probe(endpoint) as bus:
        return resolve(bus, arg, (*NEEDED, "recorder"))


def write_outputs(out: Path, results: list[dict], time_limit_s: float) -> dict:
    from sgtm.metrics import markdown, plot_knots_over_time, table_i

    table = table_i(results, time_limit_s)
    (out / "table.json").write_text(json.dumps(table, indent=2))
    (out / "table.md").write_text(markdown(table))
    if results:
        plot_knots_over_time(results, str(out / "knots_over_time.png"), time_limit_s)
    return table


def run(args) -> int:
    from tqdm import tqdm

    from orchestrator.config import POLICIES
    from orchestrator.rollout import report_json
    from sgtm.run import rollout
    from sgtm.compose import ComposeError
    from sgtm.stack import Stack, StackError, interrupt_on_sigterm
    from services.bus import Bus, BusError, RemoteError, bus_endpoints, export_tls
    from services.bus.ports import free_endpoint
    from sgtm.cells import CellError, idle

    export_tls(args.tls)  # its router and every cell's services inherit $SGTM_TLS

    tiers = [int(t) for t in args.tiers.split(",") if t]
    policies = [p for p in args.policies.split(",") if p]
    bad = [p for p in policies if p not in POLICIES] + [str(t) for t in tiers if t not in (1, 2, 3)]
    if bad or args.rollouts < 1 or args.jobs < 1:
        print(f"sgtm bench: bad --tiers/--policies/--rollouts/--jobs ({', '.join(bad) or 'counts must be >= 1'}); "
              f"policies: {', '.join(POLICIES)}", file=sys.stderr)
        return 2
    from orchestrator.config import parse_settings

    try:
        settings = {p: parse_settings(args.set, p) for p in policies}
    except ValueError as e:
        print(f"sgtm bench: {e}", file=sys.stderr)
        return 2
    last = args.seed + args.rollouts - 1
    if not args.calibration and args.seed < EVAL_SEED_START:
        print(f"sgtm bench: seeds from {EVAL_SEED_START:,} up (below are training seeds; --calibration to tune on them)",
              file=sys.stderr)
        return 2
    if args.calibration and last >= EVAL_SEED_START:
        print(f"sgtm bench --calibration: seeds below {EVAL_SEED_START:,} only (those above are for evaluation)", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.json"
    results: list[dict] = json.loads(results_path.read_text()) if args.resume and results_path.exists() else []
    have = {(r["tier"], r["seed"], r["policy"]) for r in results}
    jobs = [(t, args.seed + i, p) for t in tiers for i in range(args.rollouts) for p in policies]
    todo = [j for j in jobs if j not in have]
    if args.cells:
        try:
            endpoint = ",".join(bus_endpoints(args.bus))
            cells = _joined_cells(endpoint, args.cells) if todo else []
        except (BusError, CellError) as e:
            print(f"sgtm bench: {e}", file=sys.stderr)
            return 2
        router = None
    else:
        if args.bus:
            print("sgtm bench: --bus goes with --cells (--jobs runs a bus of its own)", file=sys.stderr)
            return 2
        endpoint = free_endpoint()
        cells = [f"bench-{j}" for j in range(min(args.jobs, len(todo)))]
        (out / "logs").mkdir(exist_ok=True)
        router_log = open(out / "logs" / "bus.log", "a")
        router = subprocess.Popen([sys.executable, "-m", "sgtm", "bus", "--bus", endpoint],
                                  stdout=router_log, stderr=subprocess.STDOUT)
    stacks: list[Stack] = []
    lock = threading.Lock()
    stopping = threading.Event()
    lost: list[str] = []  # cells whose orchestrator stopped answering
    q: queue.Queue = queue.Queue()
    for j in todo:
        q.put(j)
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="bench", unit="rollout", file=sys.stderr)

    def worker(cell: str) -> None:
        with Bus(endpoint, cell=cell, name="client") as bus:
            while not stopping.is_set() and not q.empty():
                try:
                    if not idle(bus):  # another client's rollout runs there: send nothing until it ends
                        stopping.wait(2.0)
                        continue
                except BusError as e:
                    if not stopping.is_set():
                        lost.append(f"{cell}: {e}")
                    return
                try:
                    job = q.get_nowait()
                except queue.Empty:
                    return
                tier, seed, policy = job
                req = m.RunRollout(id="", tier=tier, seed=seed, policy=policy, time_limit_s=args.time_limit,
                                   perception_charge_s=args.perception_charge, settings=settings[policy])
                try:
                    r = report_json(rollout(bus, req))
                except RemoteError as e:
                    if e.kind == "busy":  # another client got there between the Ping and the request
                        q.put(job)
                        continue
                    r = error_result(job, str(e))
                except BusError as e:
                    if stopping.is_set():  # the benchmark was interrupted: not the rollout's failure
                        return
                    r = error_result(job, str(e))
                with lock:
                    results.append(r)
                    results.sort(key=lambda x: (x["tier"], x["policy"], x["seed"]))
                    tmp = results_path.with_suffix(".tmp")
                    tmp.write_text(json.dumps(results, indent=1))
                    os.replace(tmp, results_path)
                    bar.update(1)
                    bar.set_postfix_str(f"T{tier} {policy} {seed}: {'verified' if r['done'] and r['untangled'] else r['failure_mode']}")

    interrupt_on_sigterm()
    try:
        t0 = time.perf_counter()
        for cell in cells if router else []:  # --jobs: the bench's own cells
            stacks.append(Stack(endpoint, cell, str(out / "recordings" / f"{cell}.mcap"), out / "logs" / f"{cell}.log",
                                args.compose, with_router=False).start())
        threads = [threading.Thread(target=worker, args=(cell,), daemon=True) for cell in cells]
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(0.5)
        bar.close()
        if not q.empty():  # every cell was lost before the last rollout was sent
            print("sgtm bench: " + "; ".join(lost) + f"; {len(results)} results kept in {results_path} (--resume goes on)",
                  file=sys.stderr)
            return 1
        write_outputs(out, results, args.time_limit)
        print((out / "table.md").read_text())
        print(f"{len(results)} rollouts in {time.perf_counter() - t0:.0f} s wall; results in {results_path}, "
              f"table in {out / 'table.md'}, plot {out / 'knots_over_time.png'}", file=sys.stderr)
        return 0
    except StackError as e:
        print(f"sgtm bench: {e}", file=sys.stderr)
        return 1
    except ComposeError as e:
        print(f"sgtm bench: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        stopping.set()
        print(f"sgtm bench: interrupted; {len(results)} results kept in {results_path} (--resume goes on)", file=sys.stderr)
        return 130
    finally:
        for s in stacks:
            s.stop()
        if router is not None:
            router.terminate()
            router.wait(30)
            router_log.close()
