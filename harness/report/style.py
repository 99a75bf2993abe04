"""What every figure of one report shares: each agent's colour, the layout of panels, axes, the
legend, and how a figure is saved."""

import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from harness import reference
from harness.report.builtin import colors, ordered

# Neighbours far apart in hue: two arms of one agent take the first two and sit side by side.
EXTRA_COLORS = ("tab:red", "tab:cyan", "tab:olive", "tab:pink", "tab:brown", "tab:gray")
# CMRmap from indigo through red to yellow: dark to light in order, and each step a change of hue
# as well, so that neighbouring settings stay apart (six settings at least 25 apart in CIELAB); below
# a quarter it runs dark blue, near sac's and near its own next step, above 0.8 too pale on white.
SWEEP_COLORMAP, SWEEP_RANGE = "CMRmap", (0.25, 0.8)
# Each published source's marker, the same in every report; a source missing here takes OTHER_MARKER.
SOURCE_MARKERS = {"SimBa repo": "o", "SimbaV2 repo": "s", "TD-MPC2 repo": "^", "pytorch_sac": "D",
                  "rl_with_resets": "v", "SpinningUp (LQNew)": "P", "DreamerV3 scores": "X",
                  "TD3 paper (v1)": "p", "Tianshou (v3)": "h", "SB3 zoo (v3)": "d"}
OTHER_MARKER = "*"
PUBLISHED_COLOR = "0.3"  # a published number that stands for several arms of one agent, drawn once
MANY = 3  # more agents than this on one axes: only the baseline keeps its band
YLIMS = ("task", "fixed")
FIXED_YLIM = (-25.0, 1025.0)  # DMC's 0–1000, with a margin so that a line at 0 or 1000 stays visible
TITLE_WIDTH = 90  # characters of a long figure title per line, about the width of two panels
LEGEND_WIDTH = 44  # characters of a legend label per line, so that a legend fits a panel's slot
TINY_SPAN = 50.0  # a return panel whose data spans less than this (5% of 0–1000) says so in its title


@dataclass(frozen=True)
class Style:
    """What every figure of one report shares: each agent's colour, the band around a mean, the y range
    of return axes ('task': each panel its own; 'fixed': 0–1000) and our protocol, which names the y axis."""
    colors: dict[str, str]
    band: str
    ylim: str
    protocol: dict[str, str]
    labels: dict[str, str] = field(default_factory=dict)  # what a figure calls an agent (`labels.labels`)
    baseline: str | None = None  # the agent the others are compared with (`context.comparisons`)

    def color(self, agent: str) -> str:
        return self.colors[agent]

    def label(self, agent: str) -> str:
        """The agent as a figure names it, ready to draw."""
        return figure_text(self.labels.get(agent, agent))

    def emphasised(self, agents: Iterable[str]) -> str | None:
        """The agent a crowded axes (more than MANY agents) draws heavy and with its band, the others
        light and without: the baseline where it is among them."""
        agents = list(agents)
        return self.baseline if len(agents) > MANY and self.baseline in agents else None


def source_marker(source: str) -> str:
    """A published source's marker, fixed by its label, so that a source looks the same in every report."""
    return SOURCE_MARKERS.get(source, OTHER_MARKER)


def palette(agents: Iterable[str], sweeps: dict[tuple[str, ...], dict[str, float]] | None = None) -> dict[str, str]:
    """A colour per agent: ours fixed in every report; the members of a base agent's sweeps
    (`merge.sweeps`, keyed by base first) a sequential colormap in the order of their settings, so
    that a curve's colour reads as its setting; any other agents (variants, arms) the spare colours
    in order, so that no two agents of one report share a colour while there are spares left."""
    swept = {}
    settings: dict[str, dict[str, set[tuple[str, float]]]] = {}  # base -> member -> its (key, value)s
    for (base, key, *_), members in (sweeps or {}).items():
        for agent, value in members.items():
            settings.setdefault(base, {}).setdefault(agent, set()).add((key, value))
    for members in settings.values():
        # A grid member sits in one sweep per key: coloured over all of its base's members at once,
        # in the order of their settings, no two share a colour.
        in_order = sorted(members, key=lambda a: sorted(members[a]))
        for k, agent in enumerate(in_order):
            low, high = SWEEP_RANGE
            swept[agent] = to_hex(colormaps[SWEEP_COLORMAP](low + (high - low) * k / max(len(in_order) - 1, 1)))
    names = [a for a in ordered(agents) if a not in swept]
    ours = colors()
    spares = iter(EXTRA_COLORS * (1 + len(names) // len(EXTRA_COLORS)))
    return {**{a: ours[a] if a in ours else next(spares) for a in names}, **swept}


@dataclass
class Panels:
    """A figure of `n` panels laid out 3 across, each a stack of `rows` axes (axes[rows, n]), with
    optionally a narrow axes right of each panel sharing its y (`side`). The grid's unused slots
    are one axes for the legend (`spare`), so a figure has no empty slot."""
    fig: Figure
    axes: np.ndarray
    side: list[Axes]
    spare: Axes | None


def panels(n: int, width: float = 4.2, height: float = 3.2, rows: int = 1, side: float = 0.0) -> Panels:
    """`side` is the side axes' width as a fraction of its panel's (0: none)."""
    ncols = min(n, 3)
    nblocks = -(-n // ncols)
    fig = Figure(figsize=(width * ncols, height * nblocks * rows + 0.9), layout="constrained")
    grid = fig.add_gridspec(nblocks * rows, ncols)
    axes = np.empty((rows, n), dtype=object)
    sides = []
    for i in range(n):
        block, col = i // ncols, i % ncols
        for r in range(rows):
            slot = grid[block * rows + r, col]
            if side:
                inner = slot.subgridspec(1, 2, width_ratios=[1 - side, side], wspace=0.0)
                axes[r, i] = fig.add_subplot(inner[0])
                sides.append(fig.add_subplot(inner[1], sharey=axes[r, i]))
            else:
                axes[r, i] = fig.add_subplot(slot)
    spare = None
    if n % ncols:
        spare = fig.add_subplot(grid[(nblocks - 1) * rows:, n % ncols:])
        spare.axis("off")
    return Panels(fig, axes, sides, spare)


def figure_text(text: str) -> str:
    """Text from a results folder (a name, a setting) as a figure must draw it: each `$` escaped, so
    that matplotlib never reads it as mathtext, which stops the figure where it cannot parse it."""
    return text.replace("$", r"\$")


def fmt_steps(x: float, _pos: object = None) -> str:
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def finish_axis(ax: Axes, title: str | None = None, ylabel: str | None = None) -> None:
    ax.xaxis.set_major_formatter(FuncFormatter(fmt_steps))
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    if ylabel:
        ax.set_ylabel(ylabel)


def return_label(protocol: dict[str, str]) -> str:
    """The y label of a return axis, naming how a seed's score is measured: 'return, 10 deterministic episodes'."""
    episodes, policy = protocol["episodes"], protocol["policy"]
    if episodes == reference.UNKNOWN:
        return "evaluation return"
    return f"return, {figure_text(episodes)} {'' if policy == reference.UNKNOWN else figure_text(policy) + ' '}episodes"


def return_axis(ax: Axes, style: Style, title: str, lo: float, hi: float) -> None:
    """A return axis: the report's y range, the protocol as its label, and a title that says where the
    data span under TINY_SPAN (humanoid-walk at 100k: 0–2 of 1000), which a per-task range would hide."""
    if style.ylim == "fixed":
        ax.set_ylim(*FIXED_YLIM)
    else:
        top = ax.get_ylim()[1]
        ax.set_ylim(bottom=-0.04 * top)  # returns are >= 0; cut published error bars that reach below
    if hi - lo < TINY_SPAN:
        title += f"\n(our returns span only {lo:.1f}–{hi:.1f} of 0–1000)"
    ax.set_title(title)
    ax.set_ylabel(return_label(style.protocol))
    ax.grid(alpha=0.3)


def stable_ids(svg: str) -> str:
    """Matplotlib names some SVG elements by a hash that includes Python object ids (clip paths),
    which differ from run to run: number every such id in order of appearance instead."""
    ids = dict.fromkeys(re.findall(r'id="([a-z][0-9a-f]{10})"', svg))
    names = {old: f"{old[0]}{i:010d}" for i, old in enumerate(ids)}
    return re.sub(r"\b[a-z][0-9a-f]{10}\b", lambda m: names.get(m.group(0), m.group(0)), svg) if names else svg


def save(fig: Figure, figures: Path, name: str) -> str:
    """Write name.png and name.svg; returns the PNG path relative to the report. The SVG carries no
    date and numbered element ids, so that the same results give the same file and a diff of a
    regenerated report shows only what changed. The saved area is the drawing's own extent, so a
    title wider than a one-panel figure is not cut off at its edges."""
    figures.mkdir(parents=True, exist_ok=True)
    fig.savefig(figures / f"{name}.png", dpi=110, bbox_inches="tight")
    svg = figures / f"{name}.svg"
    fig.savefig(svg, metadata={"Date": None}, bbox_inches="tight")
    svg.write_text(stable_ids(svg.read_text()))
    return f"figures/{name}.png"


Entry = tuple[object, str]  # a legend handle (an artist, or a tuple of them drawn side by side) and its label


def legend(grid: Panels, groups: list[list[Entry]]) -> None:
    """One legend for the figure, in its spare slot where it has one, else below the panels; each
    group of entries starts a new row (below) or follows the last (in the slot). Entries read down
    each column and then on to the next, as matplotlib fills a legend and as a key is read. Columns
    are capped by the width at hand, so that long labels are never cut off."""
    entries = [e for group in groups for e in group]
    longest = max(len(line) for _, label in entries for line in label.splitlines())
    handler = {tuple: HandlerTuple(ndivide=None)}
    if grid.spare is not None:
        width = grid.spare.get_position().width * grid.fig.get_figwidth()
        ncols = max(1, min(len(entries), int(width / (0.8 + 0.07 * longest))))
        grid.spare.legend(*zip(*entries), loc="center", ncols=ncols, frameon=False, fontsize=9, handler_map=handler)
        return
    ncols = max(1, min(max(len(g) for g in groups), int(grid.fig.get_figwidth() / (0.8 + 0.075 * longest))))
    blank = (Line2D([], [], alpha=0.0), " ")
    table: list[list[Entry]] = []
    for group in groups:
        height = -(-len(group) // ncols)
        padded = group + [blank] * (height * ncols - len(group))
        table += [[padded[c * height + r] for c in range(ncols)] for r in range(height)]
    # One legend of the whole table: its columns run through every group's rows in turn.
    ordered_entries = [table[r][c] for c in range(ncols) for r in range(len(table))]
    # The legend below takes its height from the panels': grow the figure by it, so that a narrow
    # figure with a long legend (one task, many agents) keeps panels of the usual size.
    lines = sum(max(len(label.splitlines()) for _, label in row) for row in table)
    grid.fig.set_figheight(grid.fig.get_figheight() + 0.21 * lines)
    grid.fig.legend(*zip(*ordered_entries), loc="outside lower center", ncols=ncols, frameon=False, fontsize=9,
                    handler_map=handler)


def one_axes(fig: Figure, ax: Axes) -> Panels:
    """A figure of one axes as `Panels`, with no spare slot: its legend goes below it."""
    return Panels(fig, np.array([[ax]]), [], None)


def agent_entries(agents: Iterable[str], style: Style, heavy: str | None = None) -> list[Entry]:
    """A key entry per agent, by its label; `heavy` (see `Style.emphasised`) drawn as its lines are."""
    return [(Line2D([], [], color=style.color(a), lw=3 if a == heavy else 2), style.label(a)) for a in agents]
