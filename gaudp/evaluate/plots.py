"""The results figures: the main plot (ours beside the paper's, per task and method, with Wilson intervals)
and the robustness plot (clean vs perturbed). Matplotlib is imported only when a figure is drawn."""

from __future__ import annotations

import os
from pathlib import Path

from gaudp.evaluate.cost_tables import CALL_PROTOCOLS
from gaudp.evaluate.tables import (
    METHOD_ORDER,
    PAPER_ABLATION,
    PAPER_LARGE_DP,
    PAPER_MAIN,
    PAPER_ROBUSTNESS,
    TASK_LABELS,
    TASK_ORDER,
    best_result,
    clean_on_seeds,
    clean_results,
    method_name,
)


def bar_series(
    results: list[dict], methods: list[str] | None = None, every_row: bool = False
) -> list[tuple[str, list, list, bool, int]]:
    """The main plot's bars: per method we evaluated (only `methods`, when given; with `every_row`, each of
    `methods` whether evaluated or not), the paper's (where it has the row) and ours (where evaluated); the
    paper's DP, DP3(XYZ) and GauDP alone when no row is left. Each (label, rate per task or None, Wilson
    (lo, hi) per task or None, ours, colour index)."""
    paper = {**PAPER_MAIN, **PAPER_ABLATION, **PAPER_LARGE_DP}
    evaluated = {method_name(r) for r in results}
    rows = evaluated if methods is None else set(methods) if every_row else evaluated & set(methods)
    rows = sorted(rows, key=lambda m: (METHOD_ORDER.get(m, len(METHOD_ORDER)), m)) or [
        "DP",
        "DP3(XYZ)",
        "GauDP",
    ]
    series: list[tuple[str, list, list, bool, int]] = []
    for ci, m in enumerate(rows):
        if m in paper:
            series.append((f"{m} (paper)", [float(v) for v in paper[m]], [None] * len(TASK_ORDER), False, ci))
        if m in evaluated:
            rs = [best_result(results, m, t, robust=False) for t in TASK_ORDER]
            series.append(
                (
                    f"{m} (ours)",
                    [None if r is None else 100 * r["success_rate"] for r in rs],
                    [None if r is None else tuple(100 * x for x in r["wilson95"]) for r in rs],
                    True,
                    ci,
                )
            )
    return series


def bar_plot(
    results: list[dict],
    path: str | os.PathLike,
    methods: list[str] | None = None,
    title: str = "",
    every_row: bool = False,
) -> Path:
    """One panel per task, one row per method: our success rate as a bar with its 95 % Wilson interval, the
    paper's number as a diamond on the same row, so a reader sees the gap and how sure we are of it at a
    glance (a diamond without a bar: not evaluated here). With no results of ours it shows the paper's DP,
    DP3(XYZ) and GauDP. `methods` and `every_row` choose the rows (bar_series)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows: dict[int, dict] = {}  # colour index -> {"name", "paper", "ours", "ci"}
    for label, vals, cis, ours, ci in bar_series(results, methods, every_row):
        row = rows.setdefault(ci, {"name": label.rsplit(" (", 1)[0], "paper": None, "ours": None, "ci": None})
        row["ours" if ours else "paper"] = vals
        if ours:
            row["ci"] = cis
    order = sorted(rows)
    colours = plt.get_cmap("tab20" if len(order) > 10 else "tab10").colors
    ncols = 3
    nrows = -(-len(TASK_ORDER) // ncols)
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(11, 0.9 + nrows * (0.55 + 0.24 * len(order))),
        dpi=110,
        sharey=True,
        squeeze=False,
    )
    y = np.arange(len(order))[::-1]  # the first method on top
    for ti, task in enumerate(TASK_ORDER):
        ax = axes[ti // ncols][ti % ncols]
        for yy, ci in zip(y, order, strict=True):
            row = rows[ci]
            ours = None if row["ours"] is None else row["ours"][ti]
            if ours is not None:
                lo, hi = row["ci"][ti]
                err = np.array([[ours - lo], [hi - ours]]).clip(
                    min=0.0
                )  # an end can sit a rounding error past
                ax.barh(yy, ours, 0.7, color=colours[ci % len(colours)], edgecolor="black", linewidth=0.4)
                ax.errorbar(ours, yy, xerr=err, fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
                r = best_result(results, row["name"], task, robust=False)
                inside = (
                    hi > 78 and ours >= 20
                )  # no room right of the interval: the count goes inside the bar
                ax.text(
                    min(ours, lo) - 2 if inside else hi + 2,
                    yy,
                    f"{r['successes']}/{r['episodes']}",
                    ha="right" if inside else "left",
                    va="center",
                    fontsize=6,
                    color="white" if inside else "black",
                )
            elif results:
                ax.text(98, yy, "not run", ha="right", va="center", fontsize=6, color="grey")
            paper = None if row["paper"] is None else row["paper"][ti]
            if paper is not None:
                ax.plot(
                    paper, yy, marker="D", markersize=4.5, color="black", markerfacecolor="white", zorder=3
                )
        ax.set_title(TASK_LABELS[task], fontsize=9)
        ax.set_xlim(0, 100)
        ax.set_xticks(range(0, 101, 25))
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", linewidth=0.3, alpha=0.6)
        ax.set_yticks(y, [rows[ci]["name"] for ci in order], fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("success rate (%)", fontsize=8)
    for extra in range(len(TASK_ORDER), nrows * ncols):
        axes[extra // ncols][extra % ncols].set_visible(False)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(facecolor="lightgrey", edgecolor="black", linewidth=0.4, label="ours (95% Wilson interval)"),
        Line2D([], [], marker="D", color="black", markerfacecolor="white", linestyle="none", label="paper"),
    ]
    fig.legend(handles=handles, loc="upper right", fontsize=8, ncol=2, frameon=False)
    fig.suptitle(
        title or "Success rate: ours (bars) and the paper's (diamonds)", fontsize=10, x=0.02, ha="left"
    )
    return save_figure(fig, path)


def robustness_plot(results: list[dict], path: str | os.PathLike) -> Path | None:
    """Per method with a perturbed result: ours clean, ours perturbed (each perturbation set its own bar, 95 %
    Wilson intervals) and the paper's perturbed number. Clean: the result on the perturbed cell's seeds when
    its episodes are at hand, else the method's best clean cell of the task. None without perturbed results."""
    robust = [r for r in results if r.get("robustness")]
    if not robust:
        return None
    clean = clean_results(results)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gaudp.evaluate.stats import wilson_interval

    groups = sorted(
        {(method_name(r), r["task"]) for r in robust},
        key=lambda g: (METHOD_ORDER.get(g[0], len(METHOD_ORDER)), g),
    )
    kinds = sorted({", ".join(r["robustness"]) for r in robust}, key=len, reverse=True)
    fig, ax = plt.subplots(figsize=(7.5, 3.8), dpi=110)
    w = 0.8 / (2 + len(kinds))
    colours = plt.get_cmap("tab10").colors
    for gi, (m, task) in enumerate(groups):
        bars = []
        mine = [r for r in robust if method_name(r) == m and r["task"] == task]
        counted = clean_on_seeds(clean, mine)
        if counted is not None:
            bars.append(("clean (ours)", *counted, 0))
        for ki, kind in enumerate(kinds):
            # of several cells of one perturbation set (two plans), the one with the most episodes
            r = max(
                (r for r in mine if ", ".join(r["robustness"]) == kind),
                key=lambda r: r["episodes"],
                default=None,
            )
            if r is not None:
                bars.append((f"{kind} (ours)", int(r["successes"]), int(r["episodes"]), 1 + ki))
        for bi, (label, k, n, ci) in enumerate(bars):
            lo, hi = wilson_interval(k, n)
            rate = 100 * k / n
            xx = gi + (bi - len(bars) / 2) * w
            ax.bar(
                xx,
                rate,
                w,
                color=colours[ci],
                edgecolor="black",
                linewidth=0.4,
                hatch="//",
                label=label if gi == 0 or label not in ax.get_legend_handles_labels()[1] else None,
            )
            ax.errorbar(
                xx,
                rate,
                yerr=[[max(0.0, rate - 100 * lo)], [max(0.0, 100 * hi - rate)]],
                fmt="none",
                ecolor="black",
                capsize=2,
            )
        if m in PAPER_ROBUSTNESS:
            xx = gi + (len(bars) - len(bars) / 2) * w
            ax.bar(
                xx,
                PAPER_ROBUSTNESS[m],
                w,
                color="grey",
                alpha=0.5,
                edgecolor="black",
                linewidth=0.4,
                label="paper (Grab Roller)"
                if "paper (Grab Roller)" not in ax.get_legend_handles_labels()[1]
                else None,
            )
    ax.set_xticks(range(len(groups)), [f"{m}\n{TASK_LABELS.get(t, t)}" for m, t in groups], fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 122)
    ax.set_yticks(range(0, 101, 20))
    ax.set_title("Robustness: clean vs perturbed (ours, 95% Wilson) and the paper's perturbed", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", ncol=4)
    return save_figure(fig, path)


# the efficiency plot's panels: (title, the run's timing key, whether a larger time is a larger bar)
_EFFICIENCY_PANELS = (
    ("training step time (x DP)", "train_step_s", True),
    *((f"policy calls/s, {label} (x DP)", f"chunk_{c}_s", False) for c, label in CALL_PROTOCOLS),
)
# the paper's ratio (2 arms, Lift Barrier) for the panel of each key: train GPU hours and FPS (the first call
# protocol's) against DP's
_PAPER_EFFICIENCY_KEY = {"train_step_s": "train_gpu_h", f"chunk_{CALL_PROTOCOLS[0][0]}_s": "fps"}


def _efficiency_rows(runs: list[dict]) -> list[tuple[str, str, str]]:
    """The runs' efficiency_rows (gaudp.evaluate.cost_tables) that the plot draws, each key once, in the first
    run's order: every method but DP and the dense heads."""
    from gaudp.evaluate.cost_tables import efficiency_rows
    from gaudp.variants import VARIANTS

    dense = {v.name for v in VARIANTS if v.head != "diffusion"}
    rows = {}
    for run in runs:
        for row in efficiency_rows(run):
            if row[0] != "dp" and row[0] not in dense:
                rows.setdefault(row[0], row)
    return list(rows.values())


def efficiency_plot(speed_runs: list[dict], path: str | os.PathLike) -> Path | None:
    """Per arm count, each method's training step time and policy call rate as a ratio to DP's in the same run
    (benchmarks/policy_speed.py), the paper's 2-arm ratios as diamonds: one sitting's ratios, the numbers that
    carry from machine to machine. Diffusion policies only: a dense head's call is one expansion, with no
    DDPM protocol to set beside DP's, and the table shows its step time. None without runs."""
    runs = sorted((r for r in speed_runs if "dp" in r.get("results", {})), key=lambda r: r.get("arms", 2))
    if not runs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from gaudp.evaluate.cost_tables import PAPER_EFFICIENCY

    rows = _efficiency_rows(runs)
    arms = [int(r.get("arms", 2)) for r in runs]
    colours = plt.get_cmap("tab10").colors
    fig, axes = plt.subplots(1, len(_EFFICIENCY_PANELS), figsize=(11, 3.6), dpi=110, sharey=True)
    w = 0.8 / max(1, len(rows))
    top, diamonds, labelled = 1.0, False, set()
    for ax, (title, key, slower_is_taller) in zip(axes, _EFFICIENCY_PANELS, strict=True):
        for ni, (name, label, paper_row) in enumerate(rows):
            if name == "gaudp_fp32" and key == "train_step_s":
                continue  # training reads cached grids, without the reconstructor: one step time for both dtypes
            offset = (ni - (len(rows) - 1) / 2) * w
            xs, ratios = [], []
            for ai, run in enumerate(runs):
                r, dp = run["results"].get(name), run["results"]["dp"]
                if r is None or r.get(key) is None or dp.get(key) is None:
                    continue
                xs.append(ai + offset)
                ratios.append(r[key] / dp[key] if slower_is_taller else dp[key] / r[key])
            ax.bar(
                xs,
                ratios,
                w,
                color=colours[ni % len(colours)],
                edgecolor="black",
                linewidth=0.4,
                label=None if label in labelled else label,
            )
            labelled.add(label)
            top = max([top, *ratios])
            for x, q in zip(xs, ratios, strict=True):
                ax.text(x, q + 0.03, f"{q:.2f}", ha="center", va="bottom", fontsize=6)
            paper, paper_dp = PAPER_EFFICIENCY.get(paper_row), PAPER_EFFICIENCY["DP"]
            if paper is not None and key in _PAPER_EFFICIENCY_KEY and 2 in arms:
                k = _PAPER_EFFICIENCY_KEY[key]
                q = paper[k] / paper_dp[k]
                ax.plot(
                    arms.index(2) + offset,
                    q,
                    marker="D",
                    markersize=5,
                    color="black",
                    markerfacecolor="white",
                    zorder=3,
                )
                top, diamonds = max(top, q), True
        ax.axhline(1.0, color="black", linewidth=0.8, linestyle="--")
        ax.set_xticks(np.arange(len(runs)), [f"{a} arms" for a in arms], fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=7)
    axes[0].set_ylim(0, 1.15 * top)
    axes[0].set_ylabel("ratio to DP (dashed line)", fontsize=8)
    from matplotlib.lines import Line2D

    handles, labels = [
        sum(hl, []) for hl in zip(*(ax.get_legend_handles_labels() for ax in axes), strict=True)
    ]
    if diamonds:
        handles.append(Line2D([], [], marker="D", color="black", markerfacecolor="white", linestyle="none"))
        labels.append("paper (2 arms; its FPS for calls/s)")
    fig.legend(handles, labels, loc="upper right", fontsize=7, ncol=3, frameon=False)
    fig.suptitle("Efficiency, one sitting per arm count: ratio to DP", fontsize=10, x=0.02, ha="left")
    return save_figure(fig, path)


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Lay out, write atomically as PNG, close."""
    import matplotlib.pyplot as plt

    from gaudp.io import atomic_path

    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path
