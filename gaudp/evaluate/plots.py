"""The results figures: the main plot (ours beside the paper's, per task and method, with Wilson intervals)
and the robustness plot (clean vs perturbed). Matplotlib is imported only when a figure is drawn."""

from __future__ import annotations

import os
from pathlib import Path

from gaudp.evaluate.tables import (
    MAIN_ROWS,
    METHOD_ORDER,
    PAPER_ABLATION,
    PAPER_MAIN,
    PAPER_ROBUSTNESS,
    TASK_LABELS,
    TASK_ORDER,
    best_result,
    clean_on_seeds,
    clean_results,
    method_name,
)


def bar_series(results: list[dict]) -> list[tuple[str, list, list, bool, int]]:
    """The main plot's bars: per method we evaluated, the paper's (where it has the row) and ours; the paper's
    DP, DP3(XYZ) and GauDP alone without results. Each (label, rate per task or None, Wilson (lo, hi) per task
    or None, ours, colour index)."""
    paper = {**PAPER_MAIN, **PAPER_ABLATION}
    methods = sorted(
        {method_name(r) for r in results}, key=lambda m: (METHOD_ORDER.get(m, len(METHOD_ORDER)), m)
    )
    series: list[tuple[str, list, list, bool, int]] = []
    for ci, m in enumerate(methods or ["DP", "DP3(XYZ)", "GauDP"]):
        if m in paper:
            series.append((f"{m} (paper)", [float(v) for v in paper[m]], [None] * len(TASK_ORDER), False, ci))
        if methods:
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


def bar_plot(results: list[dict], path: str | os.PathLike) -> Path:
    """Per task, every method we evaluated: the paper's number (plain bar) beside ours (hatched, same colour,
    95 % Wilson interval as the error bar), so a reader sees the gap and how sure we are of it at a glance.
    With no results of ours it shows the paper's DP, DP3(XYZ) and GauDP."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    series = bar_series(results)
    colours = plt.get_cmap("tab10").colors
    x = np.arange(len(TASK_ORDER))
    w = 0.8 / max(1, len(series))
    fig, ax = plt.subplots(figsize=(11, 4.2), dpi=110)
    for i, (label, vals, cis, ours, ci) in enumerate(series):
        xs = x + (i - (len(series) - 1) / 2) * w
        v = [0.0 if a is None else a for a in vals]
        bars = ax.bar(
            xs,
            v,
            w,
            label=label,
            color=colours[ci % len(colours)],
            alpha=1.0 if ours else 0.45,
            hatch="//" if ours else None,
            edgecolor="black",
            linewidth=0.4,
        )
        for b, a in zip(bars, vals, strict=True):
            if a is None:
                b.set_visible(False)
        have = [(xx, a, c) for xx, a, c in zip(xs, vals, cis, strict=True) if a is not None and c is not None]
        if have:
            xx, a, c = zip(*have, strict=True)
            err = np.array(  # clipped at 0: an interval's end can sit a rounding error past its rate
                [
                    [ai - lo for ai, (lo, _) in zip(a, c, strict=True)],
                    [hi - ai for ai, (_, hi) in zip(a, c, strict=True)],
                ]
            ).clip(min=0.0)
            ax.errorbar(xx, a, yerr=err, fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
    ax.set_xticks(x, [TASK_LABELS[t] for t in TASK_ORDER], fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title("Success rate: the paper (plain) vs ours (hatched, 95% Wilson interval)")
    ax.legend(fontsize=7, ncol=2)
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
        key=lambda g: (MAIN_ROWS.index(g[0]) if g[0] in MAIN_ROWS else 99, g),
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
            r = next((r for r in mine if ", ".join(r["robustness"]) == kind), None)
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
