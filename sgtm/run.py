"""`sgtm run --tier T --seed S [--policy P] [--record FILE] [--rerun FILE] [--json]`: one
rollout, recorded.

Uses the cell's services when they are running (`sgtm up`), else starts those of compose.yaml
for the rollout's length (their logs go beside the recording). Resets the world to (tier,
seed), asks the orchestrator for one rollout, and prints the result: knots over time,
untangled or not, DONE or not, robot and wall time per step, actions, failure mode.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import msgspec

from schemas import messages as m
from sgtm.seeds import EVAL_SEED_START



def add_parser(sub) -> None:
    from orchestrator.config import POLICIES

    p = sub.add_parser("run", help="one simulated rollout, recorded")
    p.add_argument("--tier", type=int, default=1, choices=(1, 2, 3), help="knots in series (default 1)")
    p.add_argument("--seed", type=int, default=EVAL_SEED_START, help="world seed (default 1,000,000)")
    p.add_argument("--policy", default="sgtm2", choices=sorted(POLICIES))
    p.add_argument("--record", default=None, help="MCAP file to record to (default: $SGTM_RECORD, else a new file under runs/)")
    p.add_argument("--rerun", default=None, metavar="FILE.rrd", help="also export the rollout to a rerun file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--time-limit", type=float, default=900.0, help="robot seconds (default 900: 15 minutes)")
    p.add_argument("--perception-charge", type=float, default=1.0, help="robot seconds per perception call (default 1)")
    p.add_argument("--max-steps", type=int, default=0, help="cut the rollout after N steps (0: no cut)")
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                   help="change a setting of the policy from its default (orchestrator/config.py), e.g. loop_repeats=0")
    p.add_argument("--bus", default=None, help="Zenoh endpoint (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    p.add_argument("--cell", default=None, help="robot cell (default: $SGTM_CELL or 'default')")
    p.add_argument("--compose", default=None, help="compose file for services it starts")
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="join a TLS cell as the client identity, and start any services on TLS, with the certificates "
                        "of `sgtm certs --out DIR` (default: $SGTM_TLS)")
    p.add_argument("--wait", type=float, default=180.0, help="seconds to wait for the services to come up")


class Progress:
    """A progress bar over one rollout's robot time, fed by orchestrator/status: only the
    statuses of the request `rid` (another client's rollout on the cell is not ours)."""

    def __init__(self, limit_s: float, rid: str):
        from tqdm import tqdm

        self.rid = rid
        self.bar = tqdm(total=round(limit_s), unit="robot s", desc="rollout", file=sys.stderr,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} robot s [{elapsed}] {postfix}")

    def __call__(self, st: m.RolloutStatus) -> None:
        if st.id != self.rid:
            return
        self.bar.n = min(self.bar.total, round(st.robot_time_s))
        self.bar.set_postfix_str(f"step {st.step}: {st.detail[:48]}")

    def close(self) -> None:
        self.bar.close()


class ResetPrompt:
    """A real cell's reset waits for its operator (services/motion/yumi_backend.py BusConfirm):
    each ResetPending on `motion/reset_pending` is asked once on this terminal, and the Enter
    answered as a ResetConfirmed (`n` then Enter declines it: the rollout fails its reset)."""

    def __init__(self, bus, stdin=None, out=None):
        self.bus, self.stdin, self.out = bus, stdin or sys.stdin, out or sys.stderr
        self.asked: set[str] = set()
        self.sub = bus.subscribe_typed("motion", "reset_pending", self._on_pending)

    def _on_pending(self, p: m.ResetPending) -> None:
        if p.id in self.asked:  # repeated until answered: asked once
            return
        self.asked.add(p.id)
        threading.Thread(target=self._ask, args=(p,), daemon=True, name="reset-prompt").start()

    def _ask(self, p: m.ResetPending) -> None:
        print(f"\nsgtm run: the arms are home. Lay the cable out for tier {p.tier}, seed {p.seed}, then press Enter "
              f"(n, Enter: decline; the reset fails in {p.timeout_s:.0f} s unanswered)", file=self.out, flush=True)
        line = self.stdin.readline()
        if not line:  # no terminal (standard input closed): leave it to the timeout, or another client
            print("sgtm run: no terminal to confirm the reset on (standard input is closed)", file=self.out, flush=True)
            return
        ok = line.strip().lower() not in ("n", "no")
        self.bus.publish("motion", "reset_confirm", m.ResetConfirmed(id=p.id, confirmed=ok, sender=self.bus.name))


REJOIN_S = 30.0  # how long a lost orchestrator may take to be seen again before the rollout counts as lost


def rollout(bus, req: m.RunRollout, wall_limit_s: float = 4 * 3600, on_rejoin=None) -> m.RolloutReport:
    """Ask the cell's orchestrator for one rollout; a RemoteError of kind "busy" at once if the
    cell runs another client's rollout. When the orchestrator's liveliness goes, it is looked for
    again for REJOIN_S: one that answers "busy <this rollout>" lived through a lost router (every
    token goes while the router restarts), and the same request is sent again, which it answers
    from its retry cache when the rollout ends; else ServiceGone (it died with the rollout: D)."""
    from schemas import codec
    from services.bus import BusError, ServiceGone

    # one id and stamp for every try: the orchestrator knows a repeat of the rollout it runs
    req = msgspec.structs.replace(req, id=req.id or bus.next_id(), stamp_ns=req.stamp_ns or codec.now_ns())
    deadline = time.monotonic() + wall_limit_s
    while True:
        try:
            return bus.call("orchestrator", req, timeout=max(1.0, deadline - time.monotonic()), watch_s=5.0)
        except ServiceGone:
            try:
                bus.wait_for(["orchestrator"], timeout=REJOIN_S)
                alive = bus.call("orchestrator", m.Ping(id=""), timeout=10).text == f"busy {req.id}"
            except BusError:  # not back, or not answering
                alive = False
            if not alive:
                raise
            if on_rejoin:
                on_rejoin()


def wait_idle(bus, every_s: float = 2.0) -> None:
    """Block until the cell's orchestrator runs no rollout (it answers Pings at once)."""
    while not bus.call("orchestrator", m.Ping(id=""), timeout=10).text.startswith("idle"):
        time.sleep(every_s)


def print_report(r: m.RolloutReport, out=sys.stdout) -> None:
    verdict = ("untangled unknown (no ground truth)" if r.untangled is None else "untangled" if r.untangled
               else f"{r.knots_over_time[-1][1] if r.knots_over_time else '?'} knot(s) left")
    done = "DONE" if r.done else "no DONE"
    fm = r.failure_mode or "-"
    print(f"rollout tier {r.tier}, seed {r.seed}, policy {r.policy}: {verdict}, {done} ({r.state}); failure mode {fm}", file=out)
    print(f"robot time {r.robot_time_s:.1f} s, wall time {r.wall_time_s:.1f} s, {r.actions} actions"
          + (f", DONE at {r.done_time_s:.1f} s" if r.done_time_s is not None else ""), file=out)
    if r.ground_truth:
        print("knots over time: " + "  ".join(f"{t:.0f}s:{k}" for t, k in r.knots_over_time), file=out)
    if r.steps:
        w = max(len(s.branch) for s in r.steps)
        print(f"{'step':>4}  {'branch':<{w}}  {'robot s':>8}  {'wall s':>7}  primitives", file=out)
        for s in r.steps:
            prims = ", ".join(sorted({p.split('/')[0] + (f' x{s.primitives.count(p)}' if s.primitives.count(p) > 1 else '') for p in s.primitives}))
            print(f"{s.step:>4}  {s.branch:<{w}}  {s.robot_time_s:>8.1f}  {s.wall_time_s:>7.1f}  {prims}", file=out)
    if r.detail:
        print(f"detail: {r.detail}", file=out)


def run(args) -> int:
    from orchestrator.rollout import report_json
    from sgtm.compose import ComposeError
    from sgtm.stack import NEEDED, Stack, StackError, drain, interrupt_on_sigterm, running, start_recorder
    from services.bus import Bus, BusError, RemoteError, ServiceGone

    if args.seed < 0:
        print("sgtm run: --seed must be >= 0", file=sys.stderr)
        return 2
    from orchestrator.config import parse_settings

    try:
        settings = parse_settings(args.set, args.policy)
    except ValueError as e:
        print(f"sgtm run: {e}", file=sys.stderr)
        return 2
    from services.recorder.mcap_sink import free_path
    from sgtm.launcher import cell_variables

    from services.bus import export_tls

    known = cell_variables(args.compose, args.bus, args.cell, args.record, args.tls)  # as `sgtm up` takes them
    export_tls(known.get("SGTM_TLS"))  # the recorder and any services it starts join the same way
    endpoint, cell = known["SGTM_BUS"], known["SGTM_CELL"]
    # an existing file is never overwritten: the recording goes beside it (and is reported)
    record = free_path(known["SGTM_RECORD"])
    Path(record).parent.mkdir(parents=True, exist_ok=True)
    router, alive = running(endpoint, cell)
    stack = recorder = None
    recorder_lost = ""
    interrupt_on_sigterm()
    try:
        if router and set(NEEDED) <= alive:
            print(f"sgtm run: using the services running in cell {cell!r}; recording to {record}", file=sys.stderr)
            recorder = start_recorder(endpoint, cell, record)
            _wait_recording(recorder)
            drain(recorder.stderr)
        elif alive:
            print(f"sgtm run: cell {cell!r} runs only {', '.join(sorted(alive))}; missing "
                  f"{', '.join(sorted(set(NEEDED) - alive))} (stop it, or start the rest with `sgtm up`)", file=sys.stderr)
            return 2
        else:
            log = Path(record).with_suffix(".log")
            print(f"sgtm run: starting the services of compose.yaml (log {log}); recording to {record}", file=sys.stderr)
            stack = Stack(endpoint, cell, record, log, args.compose, with_router=not router, ready_timeout=args.wait).start()
        with Bus(endpoint, cell=cell, name="client") as bus:
            req = m.RunRollout(id=bus.next_id(), tier=args.tier, seed=args.seed, policy=args.policy,
                               time_limit_s=args.time_limit, perception_charge_s=args.perception_charge,
                               max_steps=args.max_steps, settings=settings)
            bus.wait_for(list(NEEDED), timeout=args.wait)
            progress = Progress(args.time_limit, req.id)
            bus.subscribe_typed("orchestrator", "status", progress)
            ResetPrompt(bus)  # a real cell's reset asks its operator here
            try:
                report = rollout(bus, req, on_rejoin=lambda: print(
                    "sgtm run: the bus was lost for a moment; the orchestrator still runs this rollout", file=sys.stderr))
            except RemoteError as e:
                if e.kind != "busy":
                    raise
                progress.close()
                print(f"sgtm run: {e.reason}", file=sys.stderr)
                if stack is not None:  # services this run started: never stopped under another's rollout
                    print("sgtm run: waiting for that rollout to end before stopping the services this run started "
                          "(Ctrl-C stops them now)", file=sys.stderr)
                    wait_idle(bus)
                return 1
            finally:
                progress.close()
            recorder_lost = _recorder_lost(recorder, stack, record)
    except ServiceGone as e:  # the orchestrator died with the rollout: nothing will report it
        print(f"sgtm run: the rollout ended as a system failure (D): {e}", file=sys.stderr)
        return 1
    except (BusError, StackError) as e:
        print(f"sgtm run: {e}", file=sys.stderr)
        return 1
    except ComposeError as e:
        print(f"sgtm run: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sgtm run: interrupted; stopping the services it started", file=sys.stderr)
        return 130
    finally:
        if recorder is not None:
            recorder.terminate()
            recorder.wait(60)
        if stack is not None:
            stack.stop()
    if args.rerun:
        from replay.rerun_view import export

        export(record, args.rerun)
        print(f"sgtm run: rerun view written to {args.rerun} (open it with `rerun {args.rerun}`)", file=sys.stderr)
    if args.json:
        print(json.dumps(report_json(report) | {"record": record}))
    else:
        print_report(report)
        print(f"recorded to {record}")
    if recorder_lost:
        print(f"sgtm run: {recorder_lost}", file=sys.stderr)
        return 1
    return 0 if report.state != "error" else 1


def _recorder_lost(recorder, stack, record: str) -> str:
    """What became of the recording when the recorder this run started died during the rollout
    ("" when it did not): a recorder of its own is not restarted (the file is cut); compose's is
    restarted by the launcher, and each restart writes a new file beside the first."""
    if recorder is not None and recorder.poll() is not None:
        return (f"the recorder died during the rollout (exit code {recorder.returncode}): {record} holds only "
                f"what it wrote before (at most its last second lost before it died; nothing after)")
    if stack is not None and (n := stack.recorder_deaths()):
        stem = Path(record).with_suffix("")
        return (f"the recorder died {n} time(s) during the rollout and was restarted: the rollout is split across "
                f"{record} and the files beside it ({stem}-N.mcap), with what was sent while it restarted lost")
    return ""


def _wait_recording(proc, timeout: float = 30.0) -> None:
    """Block until the recorder says it records (its subscriptions are up)."""
    deadline = time.monotonic() + timeout
    for raw in iter(proc.stderr.readline, b""):
        if b"recording" in raw or time.monotonic() > deadline:
            return
    raise RuntimeError(f"the recorder exited with code {proc.wait()} before it recorded")
