"""Plot styling, figure output and the plotting helpers shared by every notebook.

Every figure is written as PNG and PDF, and the numbers behind it as CSV, under one name. One
palette: every algorithm (and named variant) has one colour and one label in every figure.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from paper_repro.algos import COLORS, LABELS  # noqa: E402
from paper_repro.analysis.results import undisturbed_level  # noqa: E402
from paper_repro.analysis.tables import paper_mass  # noqa: E402
from paper_repro.disturbances import is_mass  # noqa: E402
from paper_repro.io import atomic_write, write_table_atomic  # noqa: E402
from paper_repro.studies import load_studies  # noqa: E402

# One palette: fixed colours and labels per algorithm (the registry's) and named variant
# (notebooks/studies.toml), the same in every figure, in the order of tables and legends.
_STUDIES = load_studies()
_VARIANTS = _STUDIES.variants
ALGO_COLORS = {
    n: _VARIANTS[n].color if n in _VARIANTS else COLORS[n]
    for n in _STUDIES.display_order()
    if n in _VARIANTS or COLORS[n]
}
ALGO_LABELS = {
    n: _VARIANTS[n].label if n in _VARIANTS else LABELS[n] for n in _STUDIES.display_order()
}
# Labels without a fixed colour (other variants) get one of these, by a stable hash of the name.
_FALLBACK_COLORS = ("#bcbd22", "#393b79", "#637939", "#843c39", "#5254a3", "#8ca252", "#ad494a")


def algo_color(label: str) -> str:
    """The colour of an algorithm or variant in every figure."""
    if label in ALGO_COLORS:
        return ALGO_COLORS[label]
    import hashlib

    digest = int(hashlib.sha256(label.encode()).hexdigest(), 16)
    return _FALLBACK_COLORS[digest % len(_FALLBACK_COLORS)]


def algo_label(label: str) -> str:
    """The name of an algorithm or variant in legends and tables."""
    return ALGO_LABELS.get(label, label)


# No creation date in the files: the same figure gives the same bytes, so regenerating unchanged
# results leaves the tracked figures untouched.
_STABLE_METADATA: dict[str, dict[str, None]] = {"png": {}, "pdf": {"CreationDate": None}}


def use_style() -> None:
    """A compact, print-friendly style."""
    import seaborn as sns

    sns.set_theme(context="paper", style="whitegrid", font_scale=1.1)
    plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 150, "savefig.bbox": "tight"})


# The title line of a figure made with a notebook's quick parameters (a smoke test, not a result).
QUICK_MARK = "QUICK RUN: small parameters, not a result"


def mark_quick(fig: plt.Figure) -> None:
    """Put :data:`QUICK_MARK` as a title line above everything the figure holds (its suptitle
    included), so that it overlaps no other text; ``savefig`` with a tight box keeps it."""
    fig.canvas.draw()
    top = fig.get_tightbbox(fig.canvas.get_renderer()).y1  # inches from the bottom
    fig.text(
        0.5,
        (top + 0.08) / fig.get_figheight(),
        QUICK_MARK,
        ha="center",
        va="bottom",
        color="#b2182b",
        fontweight="bold",
        fontsize=11,
    )


def save_figure(
    fig: plt.Figure,
    figures_dir: str | os.PathLike,
    name: str,
    data: pd.DataFrame | None = None,
    quick: bool = False,
) -> list[Path]:
    """Write ``name.png`` and ``name.pdf`` (and ``name.csv`` from ``data``) into ``figures_dir``.

    ``quick``: the notebook ran with its quick parameters; the figure gets :data:`QUICK_MARK`
    as a title line (every notebook passes its ``quick`` parameter).
    """
    out = Path(figures_dir)
    written = []
    if quick:
        mark_quick(fig)
    _record_layout(fig, name)
    for ext in ("png", "pdf"):
        written.append(
            atomic_write(
                out / f"{name}.{ext}",
                lambda p, e=ext: fig.savefig(p, format=e, metadata=_STABLE_METADATA[e]),
            )
        )
    if data is not None:
        written.append(save_table(data, figures_dir, name))
    _show_in_notebook(out / f"{name}.png")
    return written


def _show_in_notebook(png: Path) -> None:
    """In a notebook kernel, display the PNG just written (the figures are drawn with Agg, which
    shows nothing): the executed notebook, and its page in the report, then hold the figure."""
    try:
        from IPython import get_ipython
    except ImportError:  # pragma: no cover - IPython comes with the notebook dependencies
        return
    shell = get_ipython()
    if shell is None or type(shell).__name__ != "ZMQInteractiveShell":
        return
    from IPython.display import Image, display

    display(Image(data=png.read_bytes(), format="png"))


def save_table(data: pd.DataFrame, figures_dir: str | os.PathLike, name: str) -> Path:
    """Write ``name.csv`` atomically (left untouched when its content is unchanged)."""
    return write_table_atomic(Path(figures_dir) / f"{name}.csv", data)


# -- helpers of the experiment figures --------------------------------------------------------
def legend_below(fig: plt.Figure, axes: Any, fontsize: float = 8) -> Any:
    """One legend for all of ``axes``, under the panels, then ``tight_layout`` around it.

    With eight algorithms a legend inside a panel covers its curves, so the entries of every
    panel (each label once; algorithms in palette order, other entries after them) go in rows
    under the figure, with as many columns as fit its width. Returns the legend (None, after a
    plain ``tight_layout``, when no panel has a labelled artist).
    """
    handles, labels = [], []
    for ax in np.ravel(axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels and not lab.startswith("_"):
                handles.append(h)
                labels.append(lab)
    if not handles:
        fig.tight_layout()
        return None
    palette = list(ALGO_LABELS.values())  # algorithms in palette order, other entries after
    order = sorted(
        range(len(labels)),
        key=lambda i: (palette.index(labels[i]) if labels[i] in palette else len(palette), i),
    )
    handles, labels = [handles[i] for i in order], [labels[i] for i in order]
    renderer = fig.canvas.get_renderer()
    for ncol in range(len(labels), 0, -1):
        legend = fig.legend(
            handles, labels, loc="lower center", ncol=ncol, fontsize=fontsize, frameon=False
        )
        box = legend.get_window_extent(renderer)
        if box.width <= 0.98 * fig.bbox.width or ncol == 1:
            break
        legend.remove()
    fig.tight_layout(rect=(0, box.height / fig.bbox.height + 0.01, 1, 1))
    return legend


def panel_figure(nrows: int, ncols: int, legend_entries: int = 0) -> tuple[plt.Figure, Any]:
    """A grid of task panels (``axes`` a ``(nrows, ncols)`` array) for a legend under it
    (:func:`legend_below`): 3.6 in per panel column (at least 5.5 in), 3.2 in per row, and
    0.3 in more per legend row beyond the first, counting about 2.6 in per legend entry, so
    that a narrow figure's many-row legend does not squash its panels."""
    width = max(3.6 * ncols, 5.5)
    per_row = max(1, int(width // 2.6))
    legend_rows = -(-legend_entries // per_row)
    height = 3.2 * nrows + 0.3 * max(0, legend_rows - 1)
    return plt.subplots(nrows, ncols, figsize=(width, height), squeeze=False)


def share_over_training_figure(
    curve: pd.DataFrame, title: str, envs: Sequence[str] = ()
) -> plt.Figure:
    """The penalised share over training, one panel per task (in the order of ``envs``, then
    any other task of ``curve``): for each cell of
    :func:`paper_repro.analysis.dose.dose_over_training`'s frame, its median run (share of an
    epoch's steps whose advantage the penalty lowered, 0-1, against environment steps) and a
    band from its lowest to its highest run. Every panel's y axis runs from 0 to 1, linear
    below 0.001 and logarithmic above, since shares run from 0 to tens of percent and tasks
    are compared by eye. One legend under the panels."""
    present = set(curve["env_id"])
    envs = [e for e in dict.fromkeys([*envs, *curve["env_id"]]) if e in present]
    fig, axes = panel_figure(1, max(1, len(envs)), legend_entries=curve["algo"].nunique())
    if not envs:
        axes[0, 0].text(0.5, 0.5, "no run logs a penalised share yet", ha="center", va="center")
        axes[0, 0].set_axis_off()
    for ax, env in zip(axes[0], envs, strict=False):
        for algo, c in curve[curve["env_id"] == env].groupby("algo", sort=False):
            c = c.sort_values("total_steps")
            color = algo_color(algo)
            ax.plot(c["total_steps"], c["median"], color=color, lw=1.5, label=algo_label(algo))
            ax.fill_between(c["total_steps"], c["lo"], c["hi"], color=color, alpha=0.15, lw=0)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_ylim(0, 1)
        ax.set_title(env, fontsize=9)
        ax.set_xlabel("environment steps")
    axes[0, 0].set_ylabel("share of steps penalised")
    fig.suptitle(title, fontsize=9)
    legend_below(fig, axes)
    return fig


# Tasks in one panel by colour and marker (colour-blind safe; the marker tells them apart in print).
_TASK_STYLES = (("#0072b2", "o"), ("#e69f00", "s"), ("#009e73", "^"), ("#cc79a7", "D"))


def spearman_scatter_figure(
    points: pd.DataFrame,
    rho_by_task: Mapping[str, tuple[float, int]],
    title: str,
    x_label: str,
    y_label: str,
    note: str = "",
) -> plt.Figure:
    """The runs behind a Spearman row pooled over tasks, one point per run
    (:func:`paper_repro.analysis.planned.spearman_points`: columns ``env_id``, ``x``, ``y``),
    each task in its own colour and marker, its legend entry giving that task's rho and number
    of runs (``rho_by_task``: task -> (rho, n); NaN rho for too few runs). Whether the pooled
    relation is one inside each task or only between the tasks is then read at a glance;
    ``note`` (the pooled and within-task numbers) goes under the panel."""
    fig, ax = plt.subplots(figsize=(5.8, 4.8))
    envs = list(dict.fromkeys(points["env_id"]))
    if not envs:
        ax.text(0.5, 0.5, "no run has both measures yet", ha="center", va="center")
        ax.set_axis_off()
    for k, env in enumerate(envs):
        color, marker = _TASK_STYLES[k % len(_TASK_STYLES)]
        sub = points[points["env_id"] == env]
        rho, n = rho_by_task.get(env, (math.nan, len(sub)))
        reading = f"ρ = {rho:+.2f}, {n} runs" if math.isfinite(rho) else f"{n} runs"
        ax.scatter(sub["x"], sub["y"], color=color, marker=marker, s=28, alpha=0.85,
                   label=f"{env.replace('-v5', '')} ({reading})")  # fmt: skip
    if envs:
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.legend(fontsize=8, frameon=False, title="task (within-task Spearman)", title_fontsize=8)
    ax.set_title(title, fontsize=9)
    if note:  # in a band of its own under the axes, clear of both axis labels
        fig.text(0.5, 0.015, note, ha="center", va="bottom", fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.11 if note else 0, 1, 1))
    return fig


def plot_band(
    ax: Any,
    curves: pd.DataFrame,
    x: str,
    algo: str,
    label: str | None = None,
    marker: str | None = None,
) -> None:
    """Mean line and a mean +- std band (std taken as 0 where undefined) of one algorithm."""
    c = curves[curves["algo"] == algo].sort_values(x)
    if c.empty:
        return
    xv = c[x].to_numpy(float)
    m = c["mean"].to_numpy(float)
    s = np.nan_to_num(c["std"].to_numpy(float))
    color = algo_color(algo)
    ax.plot(
        xv,
        m,
        color=color,
        marker=marker,
        ms=3,
        lw=1.5,
        label=label if label is not None else algo_label(algo),
    )
    ax.fill_between(xv, m - s, m + s, color=color, alpha=0.2, lw=0)


def disturbance_x(disturbance: str, env_id: str) -> tuple[str, str]:
    """The column and axis label for the x-axis of a disturbance figure.

    Mass: the torso mass in the paper's units (k times the paper's default) where the paper gives
    one, else today's torso mass; observation disturbances: eps.
    """
    from paper_repro.disturbances import axis_of

    return axis_of(disturbance, env_id)


def plot_disturbance_row(
    axes: Sequence[Any],
    curves: pd.DataFrame,
    disturbance: str,
    envs: Sequence[str],
    algos: Sequence[str],
) -> None:
    """One panel per env of return (mean +- std over seeds) against the disturbance size, with
    the undisturbed setting (training mass, eps = 0) marked by a dashed line."""
    for ax, env in zip(axes, envs, strict=True):
        c = curves[(curves["env_id"] == env) & (curves["disturbance"] == disturbance)]
        xcol, xlabel = disturbance_x(disturbance, env)
        if c.empty:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        for a in algos:
            plot_band(ax, c, xcol, a, marker="o")
        u = undisturbed_level(disturbance)
        if is_mass(disturbance) and not c.empty:
            at = c[np.isclose(c["level"].astype(float), 1.0)]
            x0 = float(at[xcol].iloc[0]) if len(at) else paper_mass(env, "mass", 1.0)
            if np.isfinite(x0):
                ax.axvline(x0, color="k", ls="--", lw=0.8, label="training mass")
        else:
            ax.axvline(u, color="k", ls="--", lw=0.8, label="undisturbed")
        ax.set_title(env)
        ax.set_xlabel(xlabel)
    if len(axes):
        axes[0].set_ylabel("return (mean ± std over seeds)")


VERDICT_MARK = {
    "holds": "✓",
    "does not hold": "✗",
    "suggestive: holds": "(✓)",  # decided on its own, not after the family's correction
    "suggestive: does not hold": "(✗)",
    "undecided": "?",
    "no data": "–",
}


def verdict_heatmap(
    ax: Any,
    cells: pd.DataFrame,
    rows: Sequence[str],
    cols: Sequence[str],
    row_labels: Sequence[str] | None = None,
    col_labels: Sequence[str] | None = None,
    fontsize: float = 8,
) -> Any:
    """P(better) as colour (0.5 white; blue above, red below) with the verdict's mark and P in
    each cell. ``cells`` has columns ``row``, ``col``, ``poi``, ``verdict``; missing cells are
    grey. Returns the image (for a colour bar)."""
    grid = np.full((len(rows), len(cols)), np.nan)
    text = [["" for _ in cols] for _ in rows]
    for r in cells.itertuples():
        if r.row in rows and r.col in cols:
            i, j = rows.index(r.row), cols.index(r.col)
            grid[i, j] = r.poi
            p = f"{r.poi:.2f}" if np.isfinite(r.poi) else ""
            text[i][j] = f"{VERDICT_MARK.get(r.verdict, '?')} {p}".strip()
    cmap = plt.get_cmap("RdBu").copy()
    cmap.set_bad("#eeeeee")
    im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=1, aspect="auto")
    for i in range(len(rows)):
        for j in range(len(cols)):
            v = grid[i, j]
            dark = np.isfinite(v) and abs(v - 0.5) > 0.35
            ax.text(
                j,
                i,
                text[i][j],
                ha="center",
                va="center",
                fontsize=fontsize,
                color="white" if dark else "black",
            )
    ax.set_xticks(range(len(cols)), list(col_labels or cols))
    ax.set_yticks(range(len(rows)), list(row_labels or rows))
    ax.tick_params(length=0)
    ax.grid(False)
    return im


def configuration_bars(
    ax: Any, summary: pd.DataFrame, configs: Sequence[str], hatched: Sequence[str] = ()
) -> None:
    """One bar per configuration (mean over seeds, std as the error bar), in its colour;
    configurations in ``hatched`` are hatched (e.g. the other discount)."""
    x = np.arange(len(configs))
    for i, c in enumerate(configs):
        row = summary[summary["algo"] == c]
        if row.empty:
            continue
        m, s = float(row["mean"].iloc[0]), float(row["std"].iloc[0])
        ax.bar(
            i,
            m,
            0.75,
            color=algo_color(c),
            hatch="//" if c in hatched else None,
            edgecolor="white",
            yerr=0.0 if not np.isfinite(s) else s,
            capsize=2,
            error_kw={"lw": 0.8},
        )
    ax.set_xticks(x, [""] * len(configs))
    ax.axhline(0, color="k", lw=0.5)


def value_heatmap(
    ax: Any,
    values: np.ndarray,
    row_labels: Sequence[str],
    col_labels: Sequence[str],
    fmt: str = "{:.0f}",
    cmap: str = "viridis",
    norm: Any = None,
    boxes: Mapping[tuple[int, int], str] | None = None,
    fontsize: float = 8,
) -> Any:
    """A grid of numbers as colours with each value written in its cell. ``boxes`` maps cells
    (row, column) to a line style drawn around them ("-" the selected cell, "--" the default).
    NaN cells are grey. Returns the image (for a colour bar)."""
    cm = plt.get_cmap(cmap).copy()
    cm.set_bad("#eeeeee")
    im = ax.imshow(np.ma.masked_invalid(values), cmap=cm, norm=norm, aspect="auto")
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            if not np.isfinite(v):
                continue
            scaled = im.norm(v)
            light = True  # a value the norm masks (0 on a log scale) is drawn as "bad": grey
            if not np.ma.is_masked(scaled):
                rgba = cm(float(scaled))
                light = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2] > 0.55
            ax.text(
                j,
                i,
                fmt.format(v),
                ha="center",
                va="center",
                fontsize=fontsize,
                color="black" if light else "white",
            )
    for (i, j), ls in (boxes or {}).items():
        ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=2, ls=ls))
    ax.set_xticks(range(len(col_labels)), list(col_labels))
    ax.set_yticks(range(len(row_labels)), list(row_labels))
    ax.tick_params(length=0)
    ax.grid(False)
    return im


# -- legibility: no overprinted text -------------------------------------------------------------
LAYOUT_ENV = "PAPER_REPRO_LAYOUT_DIR"  # if set, save_figure records each figure's text boxes there


def text_boxes(fig: plt.Figure) -> list[dict[str, Any]]:
    """The figure's titles, suptitle, axis labels, legends, in-axes texts (cell annotations) and
    tick labels with their extents in display pixels: ``kind``, ``text``, ``axes`` (index or -1
    for the figure) and ``box`` (x0, y0, x1, y1)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    out: list[dict[str, Any]] = []

    def add(kind: str, artist: Any, axes: int) -> None:
        if artist is None or not artist.get_visible():
            return
        text = artist.get_text() if hasattr(artist, "get_text") else kind
        if hasattr(artist, "get_text") and not str(text).strip():
            return
        bb = artist.get_window_extent(renderer)
        if bb.width <= 0 or bb.height <= 0:
            return
        out.append(
            {"kind": kind, "text": str(text), "axes": axes, "box": [bb.x0, bb.y0, bb.x1, bb.y1]}
        )

    suptitle = getattr(fig, "_suptitle", None)
    add("suptitle", suptitle, -1)
    for t in fig.texts:
        if t is not suptitle:  # the suptitle is one of the figure's texts too
            add("figure text", t, -1)
    for lg in fig.legends:
        add("legend", lg, -1)
    for i, ax in enumerate(fig.axes):
        if not ax.get_visible():
            continue
        for t in (ax.title, getattr(ax, "_left_title", None), getattr(ax, "_right_title", None)):
            add("title", t, i)
        add("xlabel", ax.xaxis.label, i)
        add("ylabel", ax.yaxis.label, i)
        add("legend", ax.get_legend(), i)
        for t in ax.texts:
            if t.get_clip_on() and not ax.bbox.overlaps(t.get_window_extent(renderer)):
                continue  # clipped away entirely: not drawn
            add("annotation", t, i)
        for kind, axis in (("xtick", ax.xaxis), ("ytick", ax.yaxis)):
            lo, hi = sorted(axis.get_view_interval())
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                # matplotlib keeps labels for ticks off the view; they are not drawn
                if tick.label1.get_visible() and lo <= tick.get_loc() <= hi:
                    add(kind, tick.label1, i)
    return out


def overlapping_texts(
    boxes: list[dict[str, Any]], tolerance: float = 1.0
) -> list[tuple[dict, dict]]:
    """Pairs of text boxes that overlap by more than ``tolerance`` pixels in both directions."""
    pairs = []
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            ax0, ay0, ax1, ay1 = a["box"]
            bx0, by0, bx1, by1 = b["box"]
            w = min(ax1, bx1) - max(ax0, bx0)
            h = min(ay1, by1) - max(ay0, by0)
            if w > tolerance and h > tolerance:
                pairs.append((a, b))
    return pairs


def _record_layout(fig: plt.Figure, name: str) -> None:
    folder = os.environ.get(LAYOUT_ENV)
    if not folder:
        return
    import json

    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / f"{name}.json").write_text(json.dumps(text_boxes(fig)))


def _no_comparisons_figure(title: str, caption: str) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(6, 1.6))
    ax.axis("off")
    ax.text(0.5, 0.5, "no comparisons in these results", ha="center", va="center")
    ax.set_title(f"{title}\n{caption}", fontsize=9)
    return fig


def claims_figure(cells: pd.DataFrame, title: str, caption: str) -> plt.Figure:
    """One claims figure: a heatmap of P(target better than baseline) per panel (sharing rows),
    each cell with P, the verdict's mark and the 95% interval; framed where the paper
    emphasises the task. ``cells`` is :func:`paper_repro.analysis.claims.claim_figure_cells`' frame."""
    from paper_repro.analysis.results import sorted_envs

    if cells.empty:
        return _no_comparisons_figure(title, caption)
    panels = list(dict.fromkeys(cells["panel"]))
    rows = list(dict.fromkeys(cells["row"]))
    envs = sorted_envs(cells.loc[cells["col"] != "all", "col"])
    cols = envs + (["all"] if (cells["col"] == "all").any() else [])
    width = 1.15 * len(cols) + 0.6
    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(2.6 + width * len(panels), 1.7 + 0.58 * len(rows)),
        squeeze=False,
        sharey=True,
        layout="constrained",
    )
    cmap = plt.get_cmap("RdBu").copy()
    cmap.set_bad("#eeeeee")
    im = None
    for ax, panel in zip(axes[0], panels, strict=True):
        sub = cells[cells["panel"] == panel]
        grid = np.full((len(rows), len(cols)), np.nan)
        for r in sub.itertuples():
            i, j = rows.index(r.row), cols.index(r.col)
            grid[i, j] = r.poi
            if not np.isfinite(r.poi):
                continue
            ax.text(
                j,
                i,
                f"{r.poi:.2f} {VERDICT_MARK.get(r.verdict, '?')}\n[{r.poi_lo:.2f}, {r.poi_hi:.2f}]"
                + effect_label(r),
                ha="center",
                va="center",
                fontsize=6.5,
                color="white" if abs(r.poi - 0.5) > 0.3 else "black",
            )
            if r.emphasis:
                ax.add_patch(
                    plt.Rectangle((j - 0.47, i - 0.45), 0.94, 0.9, fill=False, ec="k", lw=1.2)
                )
        im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=1, aspect="auto")
        ax.set_xticks(range(len(cols)), [c.replace("-v5", "") for c in cols], fontsize=8)
        ax.set_yticks(range(len(rows)), rows, fontsize=7.5)
        ax.tick_params(length=0)
        ax.grid(False)
        ax.set_title(panel, fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), label="P(target better than baseline)", shrink=0.8)
    fig.suptitle(
        f"{title}\n{caption}. ✓ holds, ✗ does not hold, ? undecided (interval and rank test must"
        " agree); framed: a task the paper emphasises.\nThird line: the relative effect (IQM"
        f" ratio - 1, or difference over the baseline's scale); {EQUIVALENT_MARK} equivalent:"
        " its 90% interval inside the margin, both one-sided tests agreeing, after the"
        " family's correction",
        fontsize=9,
    )
    return fig


EQUIVALENT_MARK = "≈"


def effect_label(row: Any) -> str:
    """A cell's effect line: "\n+5% ≈" (≈ when the row is equivalent after the correction),
    or "" for a row without an effect."""
    effect = getattr(row, "effect", np.nan)
    if not np.isfinite(effect):
        return ""
    mark = f" {EQUIVALENT_MARK}" if getattr(row, "equivalence", "") == "equivalent" else ""
    return f"\n{effect:+.0%}{mark}"


# Verdict -> marker colour of :func:`interval_figure` (suggestive: the light shade).
VERDICT_COLOUR = {
    "holds": "#08519c",
    "suggestive: holds": "#6baed6",
    "does not hold": "#a50f15",
    "suggestive: does not hold": "#fb6a4a",
}
UNDECIDED_COLOUR = "#737373"


def interval_figure(cells: pd.DataFrame, title: str, caption: str) -> plt.Figure:
    """P(target better than baseline) with its 95% interval, one line per comparison, the
    comparisons of each panel (a family of questions) in a block of their own, stacked; the
    marker says the verdict after the family's correction. Beside it, the relative effect with
    its 95% (thin) and 90% (thick) intervals and the equivalence margin (shaded): "how large",
    beside "which side". For one task's many questions, where a heatmap would be a diagonal of
    mostly empty panels. ``cells``: the frame of :func:`claims_figure` (``col`` is not used)."""
    from matplotlib.lines import Line2D

    if cells.empty:
        return _no_comparisons_figure(title, caption)
    panels = list(dict.fromkeys(cells["panel"]))
    sizes = [int((cells["panel"] == p).sum()) for p in panels]
    fig, axes = plt.subplots(
        len(panels),
        2,
        figsize=(13, 1.6 + 0.5 * len(panels) + 0.24 * sum(sizes)),
        sharex="col",
        squeeze=False,
        gridspec_kw={"height_ratios": [n + 0.6 for n in sizes], "width_ratios": [1.15, 1]},
        layout="constrained",
    )
    effects = pd.to_numeric(cells.get("effect_lo", pd.Series(dtype=float)), errors="coerce")
    his = pd.to_numeric(cells.get("effect_hi", pd.Series(dtype=float)), errors="coerce")
    margins = pd.to_numeric(cells.get("margin", pd.Series(dtype=float)), errors="coerce")
    span = float(np.nanmax([0.3, *np.abs(effects.dropna()), *np.abs(his.dropna())]))
    span = min(span, 1.0) * 1.05
    for (ax, ex), panel in zip(axes, panels, strict=True):
        sub = cells[cells["panel"] == panel].reset_index(drop=True)
        m = float(margins[cells["panel"] == panel].max()) if len(margins) else np.nan
        _interval_panel(ax, ex, sub, panel, m, span)
    axes[-1, 0].set_xlabel("P(target better than baseline)\nwith its 95% bootstrap interval")
    axes[-1, 1].set_xlabel(
        "relative effect (IQM ratio - 1, or difference over the baseline's scale)\n"
        "95% interval thin, 90% thick; shaded: the equivalence margin"
    )
    legend = [
        Line2D([], [], marker="o", ls="", color=c, label=f"{VERDICT_MARK[v]} {v}")
        for v, c in VERDICT_COLOUR.items()
    ] + [
        Line2D([], [], marker="o", ls="", color=UNDECIDED_COLOUR, label="? undecided"),
        Line2D([], [], marker="D", ls="", color=EQUIVALENT_COLOUR, label="≈ equivalent"),
    ]
    fig.legend(handles=legend, loc="outside lower center", ncol=6, fontsize=8, frameon=False)
    fig.suptitle(
        f"{title}\n{caption}. A verdict needs the interval and the rank test to agree, then the"
        " family's correction; (✓)/(✗): decided on its own p only",
        fontsize=9,
    )
    return fig


def _interval_panel(
    ax: plt.Axes, ex: plt.Axes, sub: pd.DataFrame, panel: str, margin: float, span: float
) -> None:
    """One family's rows: P(better) with its interval on ``ax``, the effect on ``ex`` (its
    margin ``margin`` shaded, the x-axis +-``span``), each row's numbers at the right."""
    from matplotlib.transforms import blended_transform_factory

    at_right = blended_transform_factory(ex.transAxes, ex.transData)
    for k, r in enumerate(sub.itertuples()):
        colour = VERDICT_COLOUR.get(r.verdict, UNDECIDED_COLOUR)
        if np.isfinite(r.poi):
            ax.errorbar(
                r.poi, k, xerr=[[r.poi - r.poi_lo], [r.poi_hi - r.poi]],
                fmt="o", color=colour, ms=4, capsize=2, lw=1.2,
            )  # fmt: skip
        _effect_line(ex, k, r)
        mark = (
            f"P {r.poi:.2f} {VERDICT_MARK.get(r.verdict, '?')}"
            if np.isfinite(r.poi)
            else "no P (see the table)"
        )
        mark += effect_label(r).replace("\n", "; ")
        ex.text(1.01, k, mark, transform=at_right, va="center", fontsize=7.5, color=colour)
    ax.axvline(0.5, color="k", lw=0.8, ls="--")
    ax.set_xlim(-0.02, 1.02)  # a marker at P = 0 or 1 shows whole
    ax.set_ylim(len(sub) - 0.5, -0.5)  # the first comparison on top
    ax.set_yticks(range(len(sub)), sub["row"], fontsize=7.5)
    ax.tick_params(axis="y", length=0)
    ax.set_title(panel, fontsize=9, loc="left")
    if np.isfinite(margin):
        ex.axvspan(-margin, margin, color="#c7e9c0", alpha=0.6, lw=0)
    ex.axvline(0.0, color="k", lw=0.8, ls="--")
    ex.set_xlim(-span, span)
    ex.set_ylim(len(sub) - 0.5, -0.5)
    ex.set_yticks([])
    ex.xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v:+.0%}"))
    ex.xaxis.set_major_locator(plt.MaxNLocator(5, symmetric=True))
    ex.tick_params(axis="x", labelsize=7.5)


EQUIVALENT_COLOUR = "#238b45"


def _effect_line(ax: Any, k: int, r: Any) -> None:
    """Row ``k`` of an effect panel: the relative effect with its 95% and 90% intervals, green
    diamonds when the row is equivalent after its family's correction; nothing without one."""
    effect = getattr(r, "effect", np.nan)
    if not np.isfinite(effect):
        return
    eq = getattr(r, "equivalence", "") == "equivalent"
    colour = EQUIVALENT_COLOUR if eq else UNDECIDED_COLOUR
    ax.plot([r.effect_lo, r.effect_hi], [k, k], color=colour, lw=0.9)
    ax.plot([r.effect_lo90, r.effect_hi90], [k, k], color=colour, lw=2.6)
    ax.plot(effect, k, marker="D" if eq else "o", color=colour, ms=4)


def spearman_figure(
    rho: pd.DataFrame,
    statistics: Sequence[str],
    statistic_labels: Sequence[str],
    disturbances: Sequence[str],
    title: str,
    note: str,
    level: float = 0.05,
) -> plt.Figure:
    """The headline of the VFR study: Spearman rho between each statistic and the drop, a
    heatmap per disturbance (rows: statistic, columns: task), ★ where p < ``level``; ``note``
    (what rho would have to be, and whether it is) is written under the panels."""
    from matplotlib.colors import Normalize

    from paper_repro.analysis.results import sorted_envs

    envs = sorted_envs(rho["env_id"]) if not rho.empty else []
    n = max(len(disturbances), 1)
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(1.2 + 1.05 * max(len(envs), 1) * ncols + 1.6, 0.9 + 1.55 * nrows + 0.9),
        squeeze=False,
        constrained_layout=True,
    )
    im = None
    for k, d in enumerate(disturbances):
        ax = axes[k // ncols, k % ncols]
        grid = np.full((len(statistics), len(envs)), np.nan)
        stars = {}
        sub = rho[rho["disturbance"] == d]
        for r in sub.itertuples():
            if r.x in statistics and r.env_id in envs:
                i, j = list(statistics).index(r.x), envs.index(r.env_id)
                grid[i, j] = r.rho
                stars[(i, j)] = bool(np.isfinite(r.p) and r.p < level)
        im = value_heatmap(
            ax,
            grid,
            statistic_labels if k % ncols == 0 else [""] * len(statistics),
            [e.replace("-v5", "") for e in envs],
            fmt="{:+.2f}",
            cmap="PuOr_r",
            norm=Normalize(-1, 1),
        )
        for (i, j), s in stars.items():
            if s:
                ax.text(j + 0.42, i - 0.42, "★", ha="right", va="top", fontsize=7)
        ax.set_title(f"{d}", fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    for k in range(len(disturbances), nrows * ncols):
        axes[k // ncols, k % ncols].set_visible(False)
    if im is not None:
        fig.colorbar(im, ax=axes, label="Spearman ρ with the drop", shrink=0.8)
    fig.suptitle(title, fontsize=10)
    fig.text(0.5, -0.01, note, ha="center", va="top", fontsize=8, wrap=True)
    return fig


# The sources of a paper-budget panel, left to right: (source, x-axis label, the runs' column).
BUDGET_SOURCES: tuple[tuple[str, str, str], ...] = (
    ("paper", "paper\nbest", ""),
    ("lite", "lite 1M\nbest", "best_ret_mean"),
    ("best", "ours 3M\nbest", "best_ret_mean"),
    ("final", "ours 3M\nfinal", "final_ret"),
)


def _cell_values(df: pd.DataFrame, cell: str, env_id: str, column: str) -> np.ndarray:
    """The finite values of ``column`` over the runs of ``cell`` on ``env_id`` (none: empty)."""
    if df.empty or column not in df:
        return np.array([])
    sel = (df["algo"] == cell) & (df["env_id"] == env_id)
    return pd.to_numeric(df.loc[sel, column], errors="coerce").dropna().to_numpy(float)


def budget_figure(
    study: pd.DataFrame,
    lite: pd.DataFrame,
    envs: Sequence[str],
    cells: Sequence[Any],
    caption: str,
) -> plt.Figure:
    """Table 1 at the paper's budget as a figure: one panel per task of ``envs``; for each of
    ``cells`` (:class:`paper_repro.studies.Table1Cell`) side by side, the paper's mean ± std
    (a bar), and every run as a point: lite's best-policy return, ours and our final return
    (:data:`BUDGET_SOURCES`), with the median of the points as a line. ``study`` and ``lite``
    are :func:`paper_repro.analysis.results.load_best` frames; returns in the task's units."""
    from paper_repro.analysis.results import env_family
    from paper_repro.analysis.tables import PAPER_TABLE1

    ncols = min(len(envs), 5)
    nrows = -(-len(envs) // ncols)
    fig, axes = panel_figure(nrows, ncols, legend_entries=len(cells))
    width = 0.8 / max(len(cells), 1)
    frames = {"lite": lite, "best": study, "final": study}
    for ax, env_id in zip(axes.flat, envs, strict=False):
        for k, cell in enumerate(cells):
            offset = (k - (len(cells) - 1) / 2) * width
            color = algo_color(cell.cell)
            for x, (source, _, column) in enumerate(BUDGET_SOURCES):
                if source == "paper":
                    m, sd = PAPER_TABLE1.get(cell.paper, {}).get(env_family(env_id), (None, None))
                    if m is not None:
                        ax.errorbar(x + offset, m, yerr=sd, fmt="D", color=color, ms=4, capsize=3)
                    continue
                v = _cell_values(frames[source], cell.cell, env_id, column)
                if len(v):
                    jitter = np.linspace(-0.3, 0.3, len(v)) * width
                    ax.plot(x + offset + jitter, v, "o", color=color, ms=3, alpha=0.6)
                    ax.hlines(np.median(v), x + offset - width / 2.5, x + offset + width / 2.5,
                              color=color, lw=1.5)  # fmt: skip
        ax.set_xticks(range(len(BUDGET_SOURCES)), [s[1] for s in BUDGET_SOURCES], fontsize=7)
        ax.set_xlim(-0.5, len(BUDGET_SOURCES) - 0.5)  # every source's place, with runs or not
        ax.set_title(env_id, fontsize=9)
        ax.set_ylabel("return", fontsize=8)
    for ax in list(axes.flat)[len(envs) :]:
        ax.axis("off")
    for cell in cells:  # one legend entry per cell
        axes.flat[0].plot([], [], "o", color=algo_color(cell.cell), label=algo_label(cell.cell))
    fig.suptitle(
        "Table 1 at the paper's budget: every run (points, median as a line) beside the paper's "
        "mean ± std (10 seeds x 3M, -v3); best = best-policy return, final = last 10 % of "
        f"epochs\n{caption}",
        fontsize=9,
    )
    legend_below(fig, axes)
    _record_layout(fig, "budget_figure")
    return fig
