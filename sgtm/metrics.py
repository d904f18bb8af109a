"""The paper's metrics over rollouts (Task Objective and Metrics, Table I, the Tier 2 figure),
computed from `sgtm run --json` results (their knots over time come from ground truth)."""

from __future__ import annotations

import math
import statistics
from collections import defaultdict

_PAPER_FAILURES = {("1", "sgtm2"): "(A) 2, (B) 1, (C) 1, (D) 1", ("2", "sgtm2-u"): "(A) 1, (B) 0, (C) 5, (D) 1",
                   ("2", "sgtm2"): "(A) 2, (B) 1, (C) 1, (D) 1", ("3", "sgtm2-u"): "(A) 1, (B) 4, (C) 6, (D) 1",
                   ("3", "sgtm2"): "(A) 5, (B) 2, (C) 2, (D) 1"}
PAPER_TABLE_I = {  # Table I of the paper: the physical robot, 12 rollouts per tier and policy
    ("1", "sgtm1"): {"verification": "3/12", "knot_1": "8/12", "actions": "5.0 ± 1.5", "knot_1_time": "189.8 ± 69.4",
                     "verification_time": "330.8 ± 127.8"},
    ("1", "sgtm2"): {"verification": "7/12", "knot_1": "10/12", "actions": "5.6 ± 1.7", "knot_1_time": "53.1 ± 7.5",
                     "verification_time": "295.9 ± 61.4"},
    ("2", "sgtm1"): {"verification": "1/12", "knot_1": "10/12", "knot_2": "6/12", "actions": "12.0",
                     "knot_1_time": "93.3 ± 16.2", "knot_2_time": "586.4 ± 165.3", "verification_time": "1079.0"},
    ("2", "sgtm2-u"): {"verification": "5/12", "knot_1": "10/12", "knot_2": "7/12", "actions": "6.0 ± 1.2",
                       "knot_1_time": "128.6 ± 41.9", "knot_2_time": "160.9 ± 26.4", "verification_time": "359.6 ± 74.6"},
    ("2", "sgtm2"): {"verification": "7/12", "knot_1": "12/12", "knot_2": "10/12", "actions": "7.7 ± 1.6",
                     "knot_1_time": "75.6 ± 21.0", "knot_2_time": "180.9 ± 26.2", "verification_time": "406.9 ± 22.0"},
    ("3", "sgtm2-u"): {"verification": "0/12", "knot_1": "12/12", "knot_2": "9/12", "knot_3": "3/12",
                       "knot_1_time": "88.7 ± 25.5", "knot_2_time": "177.3 ± 28.3", "knot_3_time": "417.7 ± 104.1"},
    ("3", "sgtm2"): {"verification": "2/12", "knot_1": "12/12", "knot_2": "9/12", "knot_3": "3/12", "actions": "12.0 ± 0.0",
                     "knot_1_time": "69.8 ± 15.1", "knot_2_time": "233.1 ± 57.6", "knot_3_time": "476.7 ± 160.1",
                     "verification_time": "704.5 ± 13.5"},
}
for _k, _f in _PAPER_FAILURES.items():
    PAPER_TABLE_I[_k]["failures"] = _f


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float] | None:
    """The 95% Wilson score interval of a rate of k in n."""
    if n <= 0:
        return None
    p = k / n
    d = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return round(max(0.0, mid - half), 3), round(min(1.0, mid + half), 3)


def first_time_at_most(knots_over_time, k: int) -> float | None:
    return next((t for t, n in knots_over_time if n <= k), None)


def verified(r: dict) -> bool:
    """Untangled and DONE within the time limit (the paper's untangling verification)."""
    return bool(r["done"] and r["untangled"] and r.get("failure_mode") is None and r.get("state") != "cut")


def _mean_sd(xs: list[float]) -> dict | None:
    if not xs:
        return None
    return {"mean": round(statistics.fmean(xs), 1), "sd": round(statistics.pstdev(xs), 1), "n": len(xs)}


SEED_SERIES = 1_000_000  # `sgtm bench --seed` series: seeds from 1,000,000, from 2,000,000, ...


def series(r: dict) -> int:
    """The first seed of the series a rollout's seed belongs to (1,000,000 for 1,000,000-1,999,999)."""
    return r["seed"] // SEED_SERIES * SEED_SERIES


def columns(results: list[dict]) -> list[tuple[str, int, str, bool, list[dict]]]:
    """Table I's columns as (key, tier, policy, pooled, rollouts): each tier and policy over its first
    seed series, the one every policy shares, so the columns compare the same world states; and
    where a policy has more series (its rollouts on seeds from 2,000,000), one pooled column
    over all of them, keyed "<tier>/<policy> pooled"."""
    groups: dict[tuple[int, str], list[dict]] = defaultdict(list)
    for r in results:
        groups[(r["tier"], r["policy"])].append(r)
    first = min((series(r) for r in results), default=0)
    out = []
    for (tier, policy), rs in sorted(groups.items()):
        own = [r for r in rs if series(r) == first] or rs
        out.append((f"{tier}/{policy}", tier, policy, False, own))
        if len(own) < len(rs):
            out.append((f"{tier}/{policy} pooled", tier, policy, True, rs))
    return out


def table_i(results: list[dict], time_limit_s: float = 900.0) -> dict:
    """{"<tier>/<policy>": row} with the rows of the paper's Table I (and "<tier>/<policy>
    pooled" rows where a policy ran more seed series: `columns`)."""
    out = {}
    for key, tier, policy, pooled, rs in columns(results):
        n = len(rs)
        seeds = sorted({series(r) for r in rs})
        row: dict = {"tier": tier, "policy": policy, "rollouts": n, "seeds_from": seeds, "pooled": pooled}
        k0 = tier
        for K in range(1, k0 + 1):
            times = [t for r in rs if (t := first_time_at_most(r["knots_over_time"], r.get("knots_initial", k0) - K)) is not None
                     and t < time_limit_s]
            row[f"knot_{K}_success"] = len(times)
            row[f"knot_{K}_interval"] = wilson(len(times), n)
            row[f"knot_{K}_time_s"] = _mean_sd(times)
        ver = [r for r in rs if verified(r)]
        row["verified"] = len(ver)
        row["verification_rate"] = round(len(ver) / n, 3) if n else None
        row["verification_interval"] = wilson(len(ver), n)
        row["actions"] = _mean_sd([r["actions"] for r in ver])
        row["verification_time_s"] = _mean_sd([r["done_time_s"] for r in ver])
        row["failures"] = {f: sum(r.get("failure_mode") == f for r in rs) for f in "ABCD"}
        row["wall_time_s"] = _mean_sd([r["wall_time_s"] for r in rs])
        out[key] = row
    return out


def _fmt(ms: dict | None) -> str:
    return "-" if ms is None else f"{ms['mean']:.1f} ± {ms['sd']:.1f}"


def _rate(k: int, n: int, ci) -> str:
    return f"{k}/{n}" + (f" ({ci[0]:.2f}-{ci[1]:.2f})" if ci else "")


def markdown(table: dict) -> str:
    """Table I as the paper lays it out, a column per tier and policy, the paper's figure for
    the same column beside each of ours; rates with their 95% Wilson intervals, times and
    actions as mean ± sd."""
    cols = list(table.values())
    paper = [PAPER_TABLE_I.get((str(c["tier"]), c["policy"]), {}) for c in cols]
    head = "| | " + " | ".join(f"Tier {c['tier']} {c['policy']}{' pooled' if c.get('pooled') else ''} | paper"
                               for c in cols) + " |"
    sep = "|---" * (2 * len(cols) + 1) + "|"
    lines = [head, sep]
    kmax = max((c["tier"] for c in cols), default=0)

    def row(name: str, ours, key: str) -> str:
        return f"| {name} | " + " | ".join(f"{ours(c)} | {p.get(key, '-')}" for c, p in zip(cols, paper)) + " |"

    for K in range(1, kmax + 1):
        lines.append(row(f"Knot {K} success", lambda c, K=K: _rate(c[f"knot_{K}_success"], c["rollouts"], c.get(f"knot_{K}_interval"))
                         if f"knot_{K}_success" in c else "-", f"knot_{K}"))
    lines.append(row("Verification", lambda c: f"**{_rate(c['verified'], c['rollouts'], c.get('verification_interval'))}**",
                     "verification"))
    lines.append(row("Avg. actions", lambda c: _fmt(c["actions"]), "actions"))
    for K in range(1, kmax + 1):
        lines.append(row(f"Avg. knot {K} time (s)", lambda c, K=K: _fmt(c.get(f"knot_{K}_time_s")), f"knot_{K}_time"))
    lines.append(row("Avg. verification time (s)", lambda c: _fmt(c["verification_time_s"]), "verification_time"))
    lines.append(row("Failures", lambda c: ", ".join(f"({f}) {n}" for f, n in c["failures"].items()), "failures"))
    lines.append(row("Avg. wall time (s)", lambda c: _fmt(c["wall_time_s"]), "wall_time"))
    return "\n".join(lines) + ("\n\nRates with their 95% Wilson intervals; times and actions as mean ± sd over the "
                               "rollouts that got there. \"paper\": Table I of the paper, the physical robot, 12 rollouts "
                               "each. Failure modes (the paper's): A timeout, B cable or knot out of the reachable "
                               "workspace, C false termination, D system error." + _series_note(cols) + "\n")


def _series_note(cols: list[dict]) -> str:
    pooled = [c for c in cols if c.get("pooled")]
    if not pooled:
        return ""
    seeds = ", ".join(f"{s:,}" for s in pooled[0]["seeds_from"])
    first = min(c["seeds_from"][0] for c in cols)
    return (f" Each column but the pooled ones is the first seed series (world seeds from {first:,}),"
            f" the same states for every policy; a pooled column holds all of its policy's rollouts (seeds from {seeds}).")


def knots_curve(r: dict, grid: list[float]) -> list[float]:
    """The rollout's knot count at each time of `grid` (held after the rollout ends)."""
    kt = r["knots_over_time"]
    out, j = [], 0
    for t in grid:
        while j + 1 < len(kt) and kt[j + 1][0] <= t:
            j += 1
        out.append(kt[j][1] if kt else float("nan"))
    return out


def plot_knots_over_time(results: list[dict], path: str, time_limit_s: float = 900.0) -> None:
    """Average knots over time per policy, one panel per tier (the paper's Tier 2 figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tiers = sorted({r["tier"] for r in results})
    grid = [time_limit_s * i / 300 for i in range(301)]
    fig, axes = plt.subplots(1, len(tiers), figsize=(5 * len(tiers), 3.6), squeeze=False)
    cols = columns(results)
    for ax, tier in zip(axes[0], tiers):
        top, colours = float(tier), {}
        for _, _, policy, pooled, rs in [c for c in cols if c[1] == tier]:
            curves = [knots_curve(r, grid) for r in rs]
            mean = [statistics.fmean(c[i] for c in curves) for i in range(len(grid))]
            (line,) = ax.plot(grid, mean, linestyle="--" if pooled else "-", color=colours.get(policy),
                              label=f"{policy}{' pooled' if pooled else ''} (n={len(rs)})")
            colours.setdefault(policy, line.get_color())  # a pooled curve in its policy's colour
            top = max(top, max(mean))
        ax.set_title(f"Tier {tier}: average knots over time")
        ax.set_xlabel("robot time (s)")
        ax.set_ylabel("knots")
        ax.set_ylim(-0.05, top + 0.3)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
