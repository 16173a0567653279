"""The time-split plot: one stacked horizontal bar per block (grasp / move / return / re-grasp
seconds, as in the paper's Tables 1-2; the closed loop's also perception and recovery, and
a bar of the whole run), blocks top to bottom in the order they were handled, written as a
PNG of a fixed pixel size with matplotlib's Agg canvas (no pyplot state)."""

from __future__ import annotations

from pathlib import Path

from soma_drake.report.records import BLOCK_CATEGORIES, CATEGORIES, TimeSplit

#: Colour of each category (colour-blind-safe palette).
COLOURS = {"grasp": "#0072B2", "move": "#E69F00", "return": "#009E73", "regrasp": "#CC79A7",
           "perception": "#56B4E9", "recovery": "#D55E00", "survey": "#56B4E9", "other": "#999999",
           "idle": "#DDDDDD"}
LABELS = {"grasp": "grasp", "move": "move", "return": "return", "regrasp": "re-grasp", "perception": "perception",
          "recovery": "recovery", "survey": "survey", "other": "other", "idle": "idle"}
#: Light colours: their values are written in black.
_LIGHT = {"perception", "survey", "idle"}


def split_from_json(data: dict) -> TimeSplit:
    """The TimeSplit a report's "time_split" entry describes."""
    categories = tuple(data.get("categories", CATEGORIES))
    block_categories = tuple(data.get("block_categories", BLOCK_CATEGORIES))
    blocks = tuple((row["piece"], {k: float(row.get(f"{k}_s", 0.0)) for k in block_categories})
                   for row in data["per_block"])
    total = {k: float(data["total"].get(f"{k}_s", 0.0)) for k in categories}
    return TimeSplit(blocks, total, float(data["total"].get("idle_s", 0.0)), float(data["assembly_time_s"]),
                     categories, block_categories)


def _stack(ax, rows, categories, longest, *, height):
    """Stacked horizontal bars, one per row of {category: s}; values written inside wide
    segments and the row's sum after it. Returns the sums."""
    left = [0.0] * len(rows)
    for category in categories:
        widths = [c.get(category, 0.0) for c in rows]
        ax.barh(list(range(len(rows))), widths, left=left, height=height, color=COLOURS[category],
                label=LABELS[category], edgecolor="white", linewidth=0.8)
        for y, (x, w) in enumerate(zip(left, widths)):
            if w >= 0.07 * longest:
                ax.text(x + w / 2, y, f"{w:.1f}", ha="center", va="center", fontsize=9,
                        color="black" if category in _LIGHT else "white", fontweight="bold")
        left = [x + w for x, w in zip(left, widths)]
    for y, x in enumerate(left):
        ax.text(x + 0.01 * longest, y, f"{x:.1f} s", va="center", fontsize=9)
    return left


def plot_time_split(split: TimeSplit, path: Path | str, *, title: str = "", size_px: tuple[int, int] = (1000, 600),
                    dpi: int = 100) -> Path:
    """Writes the plot to `path` (PNG, exactly size_px pixels); returns the path.

    A closed-loop split (its block categories include perception and recovery) gets a
    second panel under the blocks: the whole run as one bar, every category and the idle
    time, including what belongs to no block (the overview, the way home)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    categories = tuple(split.block_categories)
    loop = categories != BLOCK_CATEGORIES
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.10, 0.42, 0.86, 0.50) if loop else (0.10, 0.22, 0.86, 0.66))
    names = [f"{i + 1}. {piece}" for i, (piece, _) in enumerate(split.blocks)]
    longest = max([sum(c.get(k, 0.0) for k in categories) for _, c in split.blocks], default=1.0) or 1.0
    _stack(ax, [c for _, c in split.blocks], categories, longest, height=0.62)
    ax.set_yticks(list(range(len(split.blocks))), names, fontsize=10)
    ax.set_ylim(max(len(split.blocks), 5) - 0.5, -0.5)  # top to bottom; bars never fatter than 1/5
    ax.set_xlim(0.0, longest * 1.12)
    ax.set_xlabel("time, s", fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    ax.set_axisbelow(True)
    avg = split.average()
    head = f"{title} — " if title else ""
    ax.set_title(f"{head}time per block: assembly {split.assembly_time:.1f} s", fontsize=12)
    if loop:
        run = [k for k in split.categories if k in COLOURS] + ["idle"]
        totals = {**split.total, "idle": split.idle}
        axt = fig.add_axes((0.10, 0.17, 0.86, 0.10))
        _stack(axt, [totals], run, split.assembly_time or 1.0, height=0.6)
        axt.set_yticks([0], ["whole run"], fontsize=10)
        axt.set_ylim(0.5, -0.5)
        axt.set_xlim(0.0, (split.assembly_time or 1.0) * 1.12)
        axt.set_xlabel("time, s", fontsize=10)
        axt.grid(axis="x", alpha=0.3)
        axt.set_axisbelow(True)
        unassigned = {k: split.total.get(k, 0.0) - sum(c.get(k, 0.0) for _, c in split.blocks)
                      for k in ("perception", "recovery")}
        note = (f"perception {split.total.get('perception', 0.0):.1f} s "
                f"({unassigned['perception']:.1f} s at no block: overview, way home), "
                f"recovery {split.total.get('recovery', 0.0):.1f} s; "
                f"mean per placed block: grasp {avg['grasp']:.2f} s, "
                f"move {avg['move']:.2f} s, return {avg['return']:.2f} s; idle {split.idle:.1f} s")
        fig.text(0.5, 0.025, note, ha="center", fontsize=9)
        handles = [Patch(color=COLOURS[k], label=LABELS[k]) for k in run]
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=len(handles),
                  frameon=False, fontsize=10)
    else:
        others = ", ".join(f"{k} {split.total.get(k, 0.0):.1f} s" for k in ("survey", "other")
                           if split.total.get(k, 0.0))
        note = (f"mean per placed block: grasp {avg['grasp']:.2f} s, move {avg['move']:.2f} s, "
                f"return {avg['return']:.2f} s; "
                f"re-grasp total {avg['regrasp_total']:.1f} s; idle {split.idle:.1f} s"
                + (f"; {others}" if others else ""))
        fig.text(0.5, 0.035, note, ha="center", fontsize=9)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=len(categories), frameon=False, fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path
