"""The paper's result tables (section 4 and the appendix) with our measured numbers beside them.

PAPER_* hold the paper's own numbers exactly as printed (success rates in %, 100 episodes each): the main
and ablation tables' per-task rates are read from the task specs (each task's file carries its row of
the paper), the robustness numbers are written here; the cost tables (efficiency, parameters) live in
gaudp.evaluate.cost_tables, the reconstruction table in gaudp.evaluate.recon_table. Our numbers come from
the evaluations' `results.json` files (gaudp.evaluate.result_files) found under a directory; a method/task
we have not evaluated shows "-". A result's method is named from its policy kind and ablation.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gaudp.evaluate.cost_tables import PAPER_EFFICIENCY, efficiency_table_markdown, fmt_params
from gaudp.evaluate.episode_log import cell_episodes, has_episode_log
from gaudp.evaluate.pairs import DEFAULT_REFERENCE, paired_reference, plan_of
from gaudp.evaluate.recon_table import recon_table_markdown
from gaudp.evaluate.result_files import (
    find_recon_compares,
    find_reliance_runs,
    find_results,
    find_speed_runs,
    protocol_of,
)
from gaudp.evaluate.stats import PairedOutcomes
from gaudp.experiments.ledger import ledger_markdown, read_ledgers
from gaudp.sim import TASKS  # noqa: E402  (the one list of tasks; labels and paper numbers live on each spec)
from gaudp.variants import VARIANTS, variant_name, variant_named

TASK_ORDER = tuple(TASKS)
TASK_LABELS = {t: spec.label for t, spec in TASKS.items()}

# The rows of the paper's main table (tab:main), of its ablation table (exp:abla-tab) plus the appendix's
# global vs local table, and of its model-size table (tab:large-dp); each task's spec holds its column of
# these numbers (TaskSpec.paper_success).
MAIN_ROWS = ("DP3(XYZ)", "DP3(XYZ+RGB)", "3D Dense Policy", "DP", "2D Dense Policy", "GauDP")
ABLATION_ROWS = ("w/ unify coor.", "w/o prefuse", "w/o Image", "w/o Gaussian", "Local GauDP", "GauDP")
LARGE_DP_ROWS = ("DP", "LargeDP", "GauDP")
# rows of the ablation and model-size tables that the main table does not have: their cells get a plot of their own
ABLATION_ONLY_ROWS = tuple(m for m in dict.fromkeys([*ABLATION_ROWS, *LARGE_DP_ROWS]) if m not in MAIN_ROWS)
# where a method's bars, plots and lists go: the paper's rows in its order, then any other method
METHOD_ORDER = {m: i for i, m in enumerate(dict.fromkeys([*MAIN_ROWS, *ABLATION_ROWS, *LARGE_DP_ROWS]))}


def _paper_rows(rows: tuple[str, ...]) -> dict[str, tuple[int, ...]]:
    return {r: tuple(TASKS[t].paper_success[r] for t in TASK_ORDER) for r in rows}


PAPER_MAIN = _paper_rows(MAIN_ROWS)
PAPER_ABLATION = _paper_rows(ABLATION_ROWS)
PAPER_LARGE_DP = _paper_rows(LARGE_DP_ROWS)
# (title, the paper's rows) of each success table, in the order `results` prints them
SUCCESS_TABLES = (
    ("Main comparison (paper Table: success rate across tasks)", PAPER_MAIN),
    ("Ablations (paper ablation table + global vs local appendix)", PAPER_ABLATION),
    ("Model size (paper: DP scaled to GauDP-full's parameter count)", PAPER_LARGE_DP),
)

# Robustness appendix (tab:robutness): Grab Roller, random lighting + distractors. Not one of our six tasks.
PAPER_ROBUSTNESS = {"task": "Grab Roller", "DP": 20, "DP3(XYZ)": 46, "GauDP": 50}

METHOD_NAMES = {
    **{(v.kind, v.ablation): v.label for v in VARIANTS},
    ("expert", "none"): "Expert (scripted replay)",
    ("hold", "none"): "Do nothing (hold)",
}


# a row with no cells of its own shows those of the variant it is, parameter for parameter (Variant.same_as):
# {"w/o Gaussian": "DP"}
STANDS_IN = {v.label: variant_named(v.same_as).label for v in VARIANTS if v.same_as}


def method_name(result: dict) -> str:
    key = (str(result.get("policy_kind")), str(result.get("ablation", "none")))
    return METHOD_NAMES.get(key, variant_name(*key))


def best_result(results: list[dict], method: str, task: str, robust: bool) -> dict | None:
    """The result with the most episodes for (method, task), clean or perturbed."""
    cands = [
        r
        for r in results
        if method_name(r) == method and r["task"] == task and bool(r.get("robustness")) == robust
    ]
    return max(cands, key=lambda r: (r["episodes"], r.get("train_step") or 0), default=None)


def _ours(r: dict | None) -> str:
    if r is None:
        return "-"
    return _rate_cell(r["success_rate"], *r["wilson95"], r["episodes"])


def _rate_cell(rate: float, lo: float, hi: float, n: int) -> str:
    """'92% [85-96] n=100': a success rate with its 95 % Wilson interval and episode count."""
    return f"{100 * rate:.0f}% [{100 * lo:.0f}-{100 * hi:.0f}] n={n}"


def clean_results(results: list[dict]) -> list[dict]:
    """The unperturbed cells of each plan's main protocol: what the plots, the paired and efficiency tables and
    a perturbed cell's clean counterpart are read from (a probe's or another sampler's cells are other
    experiments: they have their own success tables and nothing else)."""
    return [r for r in results if not r.get("robustness") and protocol_of(r) == ""]


def _success_table(
    title: str, paper: dict[str, tuple], results: list[dict], extra_methods: list[str]
) -> tuple[list[str], set[str]]:
    """The table's markdown lines and the rows that have cells of their own (not a stand-in's)."""
    cols = " | ".join(f"{TASK_LABELS[t]} paper | ours" for t in TASK_ORDER)
    lines = [
        f"### {title}",
        "",
        f"| Method | {cols} | Avg paper | Avg ours |",
        "|---" * (2 + 2 * len(TASK_ORDER) + 1) + "|",
    ]
    measured: set[str] = set()
    shown: list[tuple[str, str, str]] = []  # (plan, task, method) of each cell of ours in the table
    for method in [*paper, *[m for m in extra_methods if m not in paper]]:
        p = paper.get(method)
        cells, ours_rates = [], []
        for i, t in enumerate(TASK_ORDER):
            r = best_result(results, method, t, robust=False)
            note = ""
            if r is not None:
                measured.add(method)
            elif method in STANDS_IN:
                r = best_result(results, STANDS_IN[method], t, robust=False)
                note = f" ({STANDS_IN[method]}'s)" if r is not None else ""
            cells.append(f"{'-' if p is None else f'{p[i]}%'} | {_ours(r)}{note}")
            if r is not None:
                ours_rates.append(r["success_rate"])
                if not note:
                    shown.append((_plan(r), t, method))
        avg_p = "-" if p is None else f"{sum(p) / len(p):.2f}%"
        n = len(ours_rates)
        avg_o = f"{100 * sum(ours_rates) / n:.1f}% ({n} task{'s' if n != 1 else ''})" if n else "-"
        lines.append(f"| {method} | {' | '.join(cells)} | {avg_p} | {avg_o} |")
    return [*lines, *_provenance_lines(shown)], measured


def _provenance_lines(shown: list[tuple[str, str, str]]) -> list[str]:
    """Which plan each cell of a table comes from, where more than one does (of a method and task evaluated
    by two plans, a table shows the cell with the most episodes): the plan with the most cells by count, the
    others' cells by name."""
    plans = sorted({p for p, _, _ in shown}, key=lambda p: (-sum(q == p for q, _, _ in shown), p))
    if len(plans) < 2:
        return []
    others = "; ".join(f"{p}: " + ", ".join(f"{t} {m}" for q, t, m in shown if q == p) for p in plans[1:])
    return ["", f"Cells from {plans[0]} ({sum(q == plans[0] for q, _, _ in shown)} cells), except {others}."]


def success_tables(results: list[dict], tag: str = "", reference: bool = False) -> list[str]:
    """One protocol's success tables (SUCCESS_TABLES). A table is printed when a row that no earlier table
    printed has cells of ours (the ablation table for an ablation cell, not for GauDP's, which the main
    table shows), or with `reference` (nothing evaluated: the paper's numbers alone). Methods in no paper
    table (the expert) join the main table."""
    in_tables = {m for _, rows in SUCCESS_TABLES for m in rows}
    extra = sorted({method_name(r) for r in results} - in_tables)
    lines: list[str] = []
    shown: set[str] = set()
    for i, (title, paper) in enumerate(SUCCESS_TABLES):
        table, measured = _success_table(f"{title}{tag}", paper, results, extra if i == 0 else [])
        if reference or measured - shown:
            lines += [*table, ""]
            shown |= set(paper) | set(extra)
    return lines


def step_cap_lines(results: list[dict]) -> list[str]:
    """Which cells stopped their episodes short of the task's limit (a step cap), and how close each cell's
    latest success came to its cap: successes crowding a cap would say the cap cost outcomes."""
    capped = [r for r in results if r.get("step_cap") and r.get("max_steps")]
    if not capped:
        return []
    lines = [
        "Step caps: episodes stop at ceil(k x the longest training demo) where that is below the task's limit "
        "(`gaudp.evaluate.step_cap`); the other cells ran to the task's limit.",
        "",
        "| task | method | k | longest demo | cap (task limit) | latest success step |",
        "|---|---|---|---|---|---|",
    ]
    for r in sorted(capped, key=lambda r: (TASK_ORDER.index(r["task"]), method_name(r))):
        wins = [int(e["first_success_step"]) for e in _episodes(r) if e.get("success")]
        # step index k is the (k + 1)-th step of the cap's max_steps
        latest = f"{max(wins)} ({100 * (max(wins) + 1) / r['max_steps']:.0f}% of the cap)" if wins else "-"
        limit = TASKS[r["task"]].max_episode_steps
        lines.append(
            f"| {r['task']} | {method_name(r)} | {r['step_cap']:g} | {r.get('longest_demo', '-')} | "
            f"{r['max_steps']} ({limit}) | {latest} |"
        )
    return [*lines, ""]


def _describe(results: list[dict]) -> str:
    """'DDPM-10, 100 episodes' style summary of the samplers and episode counts in a protocol's results."""
    steps = sorted({str(r.get("inference_steps") or "policy default") for r in results})
    eps = sorted({int(r["episodes"]) for r in results})
    return f"denoising steps {', '.join(steps)}; {', '.join(map(str, eps))} episodes per cell"


def build_tables(results: list[dict], speed_runs: list[dict] = ()) -> str:
    """Markdown: the success tables (main, ablations, model size) per eval protocol, efficiency (from the evals,
    and from each policy_speed run), robustness; paper columns beside ours. A section with no cell of ours is
    left out, except that with no clean cell at all every success table is printed with the paper's numbers
    alone (and with no result at all, every section)."""
    parts = [
        "# Results: paper vs this reproduction",
        "",
        "Ours: success rate, 95% Wilson interval, number of episodes (seeds from 1000). '-' = not evaluated; "
        "a table with no cell of ours here is left out.",
        "",
    ]
    clean = [r for r in results if not r.get("robustness")]  # perturbed cells have a table of their own
    for proto in sorted({protocol_of(r) for r in clean}) or [""]:
        rs = [r for r in clean if protocol_of(r) == proto]
        tag = f" [protocol {proto}: {_describe(rs)}]" if proto else (f" [{_describe(rs)}]" if rs else "")
        parts += success_tables(rs, tag, reference=not clean)
        parts += step_cap_lines(rs)
    robust = [r for r in results if r.get("robustness")]
    reference = not results
    results = clean_results(results)
    parts += paired_lines(results)
    parts += _eval_efficiency_lines(results, reference)
    for run in speed_runs:
        parts += [
            f"### Efficiency, measured in one run ({run.get('arms', 2)} arms)",
            "",
            *efficiency_table_markdown(run),
            "",
        ]
    if robust or reference:
        parts += _robustness_lines(results, robust)
    while parts[-1] == "":
        parts.pop()
    return "\n".join(parts) + "\n"


@dataclass(frozen=True)
class PairedRow:
    """A row of the paired table: a cell (its task's `method`) against its reference cell on their shared
    seeds, with its p-value Holm-adjusted for every row of the table it is read in."""

    task: str
    method: str
    reference_plan: str  # the plan of the cell it is read against
    pair: PairedOutcomes
    holm: float


def paired_rows(clean: list[dict]) -> list[PairedRow]:
    """Each cell the success tables show beside its reference cell (gaudp.evaluate.pairs: its task's GauDP
    cell), in task and method order; none without such a pair. The Holm p's adjust over every row here, so
    one row's moves whenever a cell is added: prose that quotes one reads it through
    gaudp.evaluate.readme_tables' values."""
    from gaudp.evaluate.stats import holm_adjusted, paired_outcomes

    ref_label = variant_named(DEFAULT_REFERENCE).label  # the table's column; its own row is paired elsewhere
    found = []
    for task in TASK_ORDER:
        methods = sorted(
            {method_name(r) for r in clean if r["task"] == task} - {ref_label},
            key=lambda m: (METHOD_ORDER.get(m, len(METHOD_ORDER)), m),
        )
        for m in methods:
            r = best_result(clean, m, task, robust=False)
            ref = paired_reference(r, clean, _entry, _entry(r)[1])
            pair = None if ref is None else paired_outcomes(_outcomes(r), _outcomes(ref))
            if pair is not None:
                found.append((task, m, _plan(ref), pair))
    adjusted = holm_adjusted([pair.p_value for *_, pair in found])
    return [PairedRow(*row, holm=h) for row, h in zip(found, adjusted, strict=True)]


def paired_lines(clean: list[dict]) -> list[str]:
    """The paired table (paired_rows) in markdown, with what its columns and its Holm column mean."""
    rows = paired_rows(clean)
    if not rows:
        return []
    ref_label = variant_named(DEFAULT_REFERENCE).label
    return [
        f"### Paired with {ref_label} on the same seeds",
        "",
        f"Each cell against its task's {ref_label} cell (`gaudp.evaluate.pairs`: the same protocol and "
        "perturbations; then one with its episodes logged, its own plan's, one with the same episode limit, the "
        "most episodes) on the seeds both ran. The seeds both solve or both fail say nothing about the gap; the "
        "ones only one solves do, and the exact McNemar test asks how likely a split at least that uneven is if "
        "the two policies were equally good (small p: a real difference). With this many rows some p is small "
        "by chance: the Holm column adjusts each p for every row of the table (Holm's step-down method), and "
        "a Holm p under 0.05 holds with the whole table read at once.",
        "",
        f"| task | method | {ref_label} cell's plan | shared seeds | method solves | {ref_label} solves | "
        f"only the method | only {ref_label} | p | Holm p |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *(
            f"| {r.task} | {r.method} | {r.reference_plan} | {r.pair.seeds} | {r.pair.a} | {r.pair.b} | "
            f"{r.pair.only_a} | {r.pair.only_b} | {r.pair.p_value:.2g} | {r.holm:.2g} |"
            for r in rows
        ),
        "",
    ]


def _outcomes(result: dict) -> dict[int, bool]:
    return {int(e["seed"]): bool(e["success"]) for e in _episodes(result)}


def _entry(result: dict) -> tuple[dict, Path | None]:
    return result, Path(result["path"]) if "path" in result else None


def _plan(result: dict) -> str:
    """The cell's plan (gaudp.evaluate.pairs.plan_of: named, else its folder's), '-' for neither."""
    return plan_of(*_entry(result)) or "-"


def efficiency_plan(clean: list[dict]) -> str | None:
    """The plan whose LiftBarrier-rf evaluations the efficiency table reads: the one with cells of the most
    of its methods (a tie goes to the plan of GauDP's table cell). One plan, because a call rate is measured
    while the cell ran, under whatever shared the machine then: rates from two plans' sittings do not
    compare."""
    lb = [r for r in clean if r["task"] == "LiftBarrier-rf" and method_name(r) in PAPER_EFFICIENCY]
    plans = {_plan(r) for r in lb}
    if not plans:
        return None
    gaudp = best_result(lb, "GauDP", "LiftBarrier-rf", robust=False)
    return max(
        sorted(plans),
        key=lambda p: (
            len({method_name(r) for r in lb if _plan(r) == p}),
            gaudp is not None and _plan(gaudp) == p,
        ),
    )


def _eval_efficiency_lines(clean: list[dict], reference: bool) -> list[str]:
    """LiftBarrier-rf's training hours, call rate and parameters as one plan's evaluations recorded them
    (efficiency_plan), beside the paper's efficiency table; nothing when no evaluation recorded any (and
    something was evaluated)."""
    plan = efficiency_plan(clean)
    cells = [r for r in clean if _plan(r) == plan]
    rows, recorded = [], False
    for method, p in PAPER_EFFICIENCY.items():
        r = best_result(cells, method, "LiftBarrier-rf", robust=False)
        got = {
            k: None if r is None else r.get(k) for k in ("train_hours", "policy_calls_per_s", "parameters")
        }
        recorded |= any(v is not None for v in got.values())
        th = "-" if got["train_hours"] is None else f"{got['train_hours']:.2f}"
        cps = "-" if got["policy_calls_per_s"] is None else f"{got['policy_calls_per_s']:.2f}"
        rows.append(
            f"| {method} | {p['train_gpu_h']} | {th} | {p['fps']} | {cps} | {fmt_params(p['params_2arm'])} | "
            f"{fmt_params(got['parameters'])} | {'-' if r is None else r.get('device')} |"
        )
    if not (recorded or reference):
        return []
    source = (
        []
        if plan in (None, "-")  # results of no plan: nothing to name
        else [
            f"From {plan}'s LiftBarrier-rf evaluations: each call rate was measured while its cell ran, beside "
            "whatever else shared the machine (train h: '-' where the cell evaluated a shipped checkpoint); the "
            "one-run table below times the methods side by side.",
            "",
        ]
    )
    return [
        "### Efficiency (Lift Barrier)",
        "",
        *source,
        "| Method | train GPU h (paper, A100) | train h (ours) | inference FPS (paper, RTX 5090) | "
        "policy calls/s (ours) | params 2-arm (paper) | params (ours) | ours device |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def _robustness_lines(clean: list[dict], robust: list[dict]) -> list[str]:
    """The perturbed cells beside the paper's robustness numbers and each one's clean cell on its seeds."""
    lines = [
        "### Robustness (random lighting, distractors, camera jitter)",
        "",
        f"Paper ({PAPER_ROBUSTNESS['task']}, lighting + 10 distractors): DP {PAPER_ROBUSTNESS['DP']}%, "
        f"DP3 {PAPER_ROBUSTNESS['DP3(XYZ)']}%, GauDP {PAPER_ROBUSTNESS['GauDP']}%. Grab Roller is not one of "
        "the six simulated tasks, so ours are on the tasks we have.",
        "",
        "Ours (clean): the method's clean cell of the task on the perturbed cell's seeds.",
        "",
        "| Method | task | perturbations | paper | ours (clean) | ours (perturbed) |",
        "|---|---|---|---|---|---|",
    ]
    order = lambda r: (METHOD_ORDER.get(method_name(r), len(METHOD_ORDER)), method_name(r))  # noqa: E731
    for r in sorted(robust, key=lambda r: (*order(r), r["task"], ",".join(r["robustness"]))):
        m = method_name(r)
        paper = PAPER_ROBUSTNESS.get(m)
        lines.append(
            f"| {m} | {r['task']} | {', '.join(r['robustness'])} | "
            f"{'-' if paper is None else f'{paper}% (Grab Roller)'} | {_clean_count(clean, [r])} | {_ours(r)} |"
        )
    if not robust:
        lines.append("| - | - | - | - | - | - |")
    return lines


def clean_on_seeds(clean: list[dict], perturbed: list[dict]) -> tuple[int, int] | None:
    """(successes, episodes) of the perturbed cells' method's best clean cell of their task, on the seeds the
    perturbed cells ran: the clean and perturbed numbers then differ only by the perturbation. Without
    logged episodes, the clean cell's whole count; None without a clean cell or without a seed in common
    (a count on other seeds would not be the same episodes perturbed)."""
    r0 = perturbed[0]
    best = best_result(clean, method_name(r0), r0["task"], robust=False)
    if best is None:
        return None
    if not all(has_episode_log(r.get("path")) for r in [best, *perturbed]):
        return int(best["successes"]), int(best["episodes"])
    seeds = {int(e["seed"]) for r in perturbed for e in _episodes(r)}
    eps = [e for e in _episodes(best) if int(e["seed"]) in seeds]
    return (sum(bool(e["success"]) for e in eps), len(eps)) if eps else None


def _clean_count(clean: list[dict], perturbed: list[dict]) -> str:
    counted = clean_on_seeds(clean, perturbed)
    if counted is None:
        return "-"
    from gaudp.evaluate.stats import wilson_interval

    k, n = counted
    return _rate_cell(k / n, *wilson_interval(k, n), n)


def _episodes(result: dict) -> list[dict]:
    return cell_episodes(result["path"], result) if "path" in result else []


def write_tables(root: str | os.PathLike, out: str | os.PathLike | None = None) -> dict[str, Any]:
    """Find results under `root`, write RESULTS.md, results.png (every method evaluated in a main protocol; the
    paper's alone with nothing evaluated), ablations.png (with
    cells of the ablation and model-size tables' own rows: those beside GauDP and DP), robustness.png (with perturbed cells) and
    efficiency.png (with policy_speed runs) into `out` (default `root`)."""
    from gaudp.io import atomic_write_text

    results = find_results(root)
    out = Path(out) if out is not None else Path(root)
    out.mkdir(parents=True, exist_ok=True)
    speed_runs = find_speed_runs(root)
    md = build_tables(results, speed_runs)
    reliance = find_reliance_runs(root)
    if reliance:
        from gaudp.evaluate.reliance import reliance_table_markdown

        md += (
            "\n### What each policy reads (`gaudp-workbench reliance`: mean joint change per arm, rad, when one input "
            "comes from another window; in brackets, as a multiple of two noise seeds' change)\n\n"
            + "\n".join(reliance_table_markdown(reliance))
            + "\n"
        )
    compares = find_recon_compares(root)
    if compares:
        md += "\n### Reconstruction per task\n\n" + "\n".join(recon_table_markdown(compares)) + "\n"
    ledgers = read_ledgers(root)
    if ledgers:
        md += "\n### Compute ledger\n\n" + ledger_markdown(ledgers)
    atomic_write_text(out / "RESULTS.md", md)
    plotted = clean_results(results)  # perturbed cells have a plot of their own
    from gaudp.evaluate.plots import bar_plot, bar_series, efficiency_plot, robustness_plot

    # with nothing evaluated, the paper's numbers alone; with only other protocols' cells, no plot
    png = bar_plot(plotted, out / "results.png") if plotted or not results else None
    ablation_png = None
    evaluated = {method_name(r) for r in plotted}
    if evaluated & set(ABLATION_ONLY_ROWS):
        # every row of the two tables, run or not; a stand-in row without cells of its own is its stand-in's row
        rows = [m for m in ABLATION_ONLY_ROWS if m in evaluated or m not in STANDS_IN]
        ablation_png = bar_plot(
            plotted,
            out / "ablations.png",
            [*rows, "DP", "GauDP"],
            "Ablations, local GauDP and LargeDP: ours (bars) and the paper's (diamonds); DP is w/o Gaussian",
            every_row=True,
        )
    robust_png = robustness_plot(results, out / "robustness.png")
    efficiency_png = efficiency_plot(speed_runs, out / "efficiency.png")
    for name, drawn in (
        ("results.png", png),
        ("ablations.png", ablation_png),
        ("robustness.png", robust_png),
        ("efficiency.png", efficiency_png),
    ):
        if drawn is None:
            (out / name).unlink(missing_ok=True)  # a plot of cells no longer under `root` would outlive them
    return {
        "results": len(results),
        "markdown": str(out / "RESULTS.md"),
        "plot": None if png is None else str(png),
        "plot_bars": [] if png is None else [label for label, *_ in bar_series(plotted)],
        "ablation_plot": None if ablation_png is None else str(ablation_png),
        "robustness_plot": None if robust_png is None else str(robust_png),
        "efficiency_plot": None if efficiency_png is None else str(efficiency_png),
        "text": md,
    }
