"""The data graph of a cell as a picture: `python -m sgtm.graph --png docs/pictures/data_graph.png`
prints the Mermaid diagram docs/architecture.md shows and draws the picture beside it, both from
schemas/keys.py (GRAPH and TOPICS), so the picture cannot drift from the code (a test compares
the diagram in the page with this one)."""

from __future__ import annotations

from schemas import keys


def _type_names(topic: str) -> str:
    """The types a key carries, less the Ping, Pong and ErrorReply every request and reply key
    carries too."""
    service, name = topic.split("/")
    main = [c.__name__ for c in keys.members(keys.TOPICS[service][name]) if c.__name__ not in ("Ping", "Pong", "ErrorReply")]
    return " | ".join(main) if len(main) <= 2 else f"{len(main)} primitive commands"


def mermaid() -> str:
    """Processes as boxes, keys as rounded nodes labelled with the types they carry; an arrow
    from a process to each key it publishes and from each key to its subscribers."""
    lines = ["flowchart LR"]
    topics = sorted({t for n in keys.GRAPH.values() for t in n.publishes})
    for t in topics:
        lines.append(f'    {t.replace("/", "_")}(["{t}<br/><small>{_type_names(t)}</small>"])')
    for name, node in keys.GRAPH.items():
        lines.append(f"    {name}[{name}]")
    for name, node in keys.GRAPH.items():
        for t in node.publishes:
            lines.append(f"    {name} --> {t.replace('/', '_')}")
    for name, node in keys.GRAPH.items():
        for t in node.subscribes:
            if t != "**":
                lines.append(f"    {t.replace('/', '_')} --> {name}")
    return "\n".join(lines)


def edges() -> dict[tuple[str, str], list[str]]:
    """(publisher, subscriber) -> the topics that go from one process to the other."""
    out: dict[tuple[str, str], list[str]] = {}
    for a, na in keys.GRAPH.items():
        for b, nb in keys.GRAPH.items():
            for t in na.publishes:
                if a != b and t in nb.subscribes:
                    out.setdefault((a, b), []).append(t)
    return out


# where each process sits in the picture: the client and the policy on the left, the services
# it calls in a column on the right, the recorder below
_AT = {"client": (0.0, 2.5), "orchestrator": (2.4, 2.5), "motion": (6.2, 5.0), "sensing": (6.2, 3.75),
       "detection": (6.2, 2.5), "tracing": (6.2, 1.25), "cagepinch": (6.2, 0.0), "recorder": (2.4, 0.3),
       "stop": (0.0, 5.0)}


def png(path: str) -> None:
    """Draw the processes and the keys between them (docs/pictures/data_graph.png): one line
    for each pair of processes that talk, labelled with the keys each way."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch

    fig, ax = plt.subplots(figsize=(11, 7))
    for name, (x, y) in _AT.items():
        ax.text(x, y, name, ha="center", va="center", fontsize=11, zorder=3,
                bbox=dict(boxstyle="round,pad=0.4", fc="#dbe9f6" if name != "recorder" else "#eeeeee", ec="#34495e"))
    e = edges()
    for a, b in sorted({tuple(sorted(pair, key=lambda n: (_AT[n][0], -_AT[n][1]))) for pair in e}):
        # a is the left one (or the upper one): arrows and labels read left to right, top to bottom
        fwd, back = e.get((a, b), []), e.get((b, a), [])
        (x0, y0), (x1, y1) = _AT[a], _AT[b]
        style = "<|-|>" if fwd and back else ("-|>" if fwd else "<|-")
        # two boxes of one column with others between them: an arc out to the right, past them
        bend = 0.25 * abs(y0 - y1) if x0 == x1 and abs(y0 - y1) > 1.3 else 0.0
        ax.add_patch(FancyArrowPatch((x0, y0), (x1, y1), arrowstyle=style, mutation_scale=14, shrinkA=30 if not bend else 12,
                                     shrinkB=30 if not bend else 12, color="#34495e", lw=1.0,
                                     connectionstyle=f"arc3,rad={-0.5 if bend else 0.0}"))
        label = "\n".join(([f"{', '.join(fwd)} \u2192"] if fwd else []) + ([f"\u2190 {', '.join(back)}"] if back else []))
        t = 0.5 if a == "client" or b == "sensing" or bend else 0.58
        ax.text(x0 + t * (x1 - x0) + bend, y0 + t * (y1 - y0), label, fontsize=7.5, ha="center", va="center", color="#1a5276",
                bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.9), zorder=2)
    ax.text(_AT["recorder"][0], _AT["recorder"][1] - 0.45, "subscribes to every key of the cell (sgtm/<cell>/**)\nand writes them to MCAP",
            ha="center", va="top", fontsize=8, color="#555555")
    ax.set_xlim(-0.7, 7.6)
    ax.set_ylim(-0.8, 5.5)
    ax.axis("off")
    ax.set_title("One cell's processes and the keys between them (sgtm/<cell>/<service>/<topic>)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--png", default=None, metavar="FILE", help="also draw the picture to FILE")
    a = ap.parse_args()
    print(mermaid())
    if a.png:
        png(a.png)
