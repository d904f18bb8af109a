"""The policies by name and their settings (`sgtm run --policy`, `sgtm bench --policies`).
Plain data, so the command line lists them without loading the policy's vision code."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyConfig:
    name: str = "sgtm2"
    reidemeister_on_trace_uncertainty: bool = True
    cagepinch_members: int = 0  # 0: the whole ensemble
    partial_dilation: bool = True
    intermediate_views: bool = True
    n_stages: int = 4  # incremental Reidemeister move: stages, a view after each but the last
    separation_margin_m: float = 0.10  # pulled apart this much beyond the traced length
    min_separation_m: float = 0.25
    exposure_pull_m: float = 0.30
    edge_pull_m: float = 0.60  # cable over the table's edge: hanging weight drags 0.3 m back
    reidemeister_lift_m: float = 0.35
    reidemeister_spread_m: float = 0.9
    reidemeister_layout: bool = True  # SGTM 2.0's wide U lay-out after the lift (SGTM 1.0: none)
    # the lay-out's ends stay this far inside the camera's view (the spread narrowed to it):
    # a view of the laid-out cable with an end outside it can prove nothing (the PhoXi sees
    # x from -0.52 to 0.43 m, the 0.9 m spread lays the right end at 0.45 m); 0: the spread as set
    layout_view_margin_m: float = 0.08
    # Termination needs recall where acting needs precision. SGTM 2.0 combines its views of
    # the incremental Reidemeister move as independent looks at one topology: with p_i the
    # highest calibrated knot score of view i (boxes down to `view_floor`), P(knot) =
    # 1 - prod(1 - p_i), and DONE only while P(knot) < `done_below`. The ablation (None) counts
    # a knot only at the operating threshold, in its one view.
    view_floor: float | None = 0.02
    done_below: float = 0.5
    doubt_floor: float = 0.1  # after a doubtful verification, knots down to this score are acted on
    # before DONE, trace the laid-out cable end to end and count the knots of the traced
    # diagram (orchestrator/traced_topology.py): loosened knots the detector misses
    traced_topology: bool = True
    cable_length_m: float = 2.7  # the cable's datasheet length: a whole-cable trace is this long
    # crossings whose passes meet at less than this many degrees are read as ambiguous (see
    # orchestrator/traced_topology.read; chosen on calibration rollouts, docs/policy.md); 0: off
    shallow_crossing_deg: float = 30.0
    # a verification whose traced topology does not prove the cable unknotted (no path of the
    # cable's length, or a knot if its ambiguous crossings went the other way) is done again,
    # up to this many times in a row, before the views alone may say DONE: the views alone
    # have missed loosened knots
    unproven_reverifications: int = 2
    # a whole-cable trace that proves the laid-out cable unknotted says DONE even over views
    # that doubt it: at the PhoXi the views score untangled curls and crossings 0.5-0.99 (on 8
    # calibration rollouts, docs/policy.md, the trace proved 8 of 24 untangled verifications,
    # 5 of them over doubting views, and 1 of the 66 knotted ones, where the views said DONE too)
    proof_overrides_views: bool = True
    # before verifying, cable that went over the table's edge (a knot may hang there, out of
    # view) is pulled back, up to this many times in a row
    edge_pulls_before_verifying: int = 3
    # no loop without progress (orchestrator/progress.py): when the knot about to be acted on
    # was already acted on `loop_repeats` times within the last `loop_window` actions with
    # nothing changed (as many knots seen, its box neither moved nor shrunk), the policy does
    # something else; 0 turns it off
    loop_window: int = 10
    loop_repeats: int = 3


@dataclass(frozen=True)
class Sgtm1Config(PolicyConfig):
    """SGTM 1.0 as the seed paper describes it against SGTM 2.0 (docs/policy.md, "SGTM 1.0"):
    cage-cage untangling on the network's points whatever their scores, a Reidemeister move
    low over the table without the lift and the U lay-out, shaking when progress is
    difficult, and DONE only when a physical trace slides from one end to the other."""

    cage_cage_lift_m: float = 0.03
    shake_after: int = 3  # untangling actions in a row that leave as many knots seen (or more): shake
    shake_lift_m: float = 0.30
    shake_amplitude_m: float = 0.06
    shake_frequency_hz: float = 2.0
    shake_cycles: int = 4
    cage_offset_m: float = 0.07  # the physical trace cages the cable this far past the held end, along it
    trace_stroke_m: float = 0.30  # it pulls the cable through the cage in strokes of this length ...
    trace_max_strokes: int = 12  # ... at most this many (3.6 m: more than the 2.7 m cable) ...
    slide_speed_m_s: float = 0.10  # ... at this speed
    stop_box_mm: float = 80.0  # where a slide stopped, the next untangling acts on a box this wide


POLICIES: dict[str, PolicyConfig] = {
    "sgtm2": PolicyConfig(),
    # the paper's ablation: no Reidemeister move on trace uncertainty, a single cage-pinch
    # network and no partial dilation, no intermediate views in the incremental Reidemeister move
    "sgtm2-u": PolicyConfig(name="sgtm2-u", reidemeister_on_trace_uncertainty=False, cagepinch_members=1,
                            partial_dilation=False, intermediate_views=False, view_floor=None,
                            traced_topology=False, unproven_reverifications=0, edge_pulls_before_verifying=0),
    # the baseline of the paper's Table I
    "sgtm1": Sgtm1Config(name="sgtm1", reidemeister_on_trace_uncertainty=False, partial_dilation=False,
                         intermediate_views=False, view_floor=None, traced_topology=False, unproven_reverifications=0,
                         edge_pulls_before_verifying=0, reidemeister_lift_m=0.02, reidemeister_layout=False,
                         layout_view_margin_m=0.0, loop_repeats=0),  # its own answer to no progress is shaking
}


def policy_config(name: str, settings: dict | None = None) -> PolicyConfig:
    """The settings of the policy called `name`, with `settings` changed from its defaults.
    ValueError names an unknown policy, an unknown setting or a value of the wrong type."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}")
    cfg = POLICIES[name]
    if not settings:
        return cfg
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    bad = sorted(k for k in settings if k not in fields or k == "name")
    if bad:
        raise ValueError(f"policy {name} has no setting {', '.join(bad)} (orchestrator/config.py)")
    for k, v in settings.items():
        want = type(fields[k])
        ok = isinstance(v, want) or (want is float and isinstance(v, int) and not isinstance(v, bool)) or fields[k] is None
        if not ok:
            raise ValueError(f"setting {k} of policy {name} is a {want.__name__}, not {v!r}")
    return dataclasses.replace(cfg, **{k: float(v) if isinstance(fields[k], float) else v for k, v in settings.items()})


def parse_settings(items: list[str], name: str) -> dict:
    """`KEY=VALUE` strings as settings of policy `name`, each value read as its default's type."""
    cfg = POLICIES.get(name)
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)} if cfg else {}
    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep or k not in fields or k == "name":
            raise ValueError(f"--set {item!r}: want KEY=VALUE with KEY a setting of policy {name} (orchestrator/config.py)")
        d = fields[k]
        try:
            if isinstance(d, bool):
                if v.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(v)
                out[k] = v.lower() in ("true", "1")
            elif isinstance(d, int):
                out[k] = int(v)
            elif isinstance(d, float) or d is None:
                out[k] = float(v)
            else:
                out[k] = v
        except ValueError:
            raise ValueError(f"--set {item!r}: {k} is a {type(d).__name__}") from None
    return out
