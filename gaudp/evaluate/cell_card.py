"""One evaluated cell as text for the terminal (`gaudp-workbench cell`): the path from a table cell to the
seeds worth replaying, and the facts a write-up of the cell quotes. Its count and interval beside the paper's,
the seeds it fails, its steps to success, each comparison on the same seeds (its task's GauDP cell by the rule
RESULTS.md pairs by, and any other variant asked for), what its policy reads, what it cost and where its
episodes replay. The web app's Results tab shows the same cell; both read gaudp.evaluate.cells.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path

from gaudp.errors import BadInputError
from gaudp.evaluate.cells import Cell, pairing
from gaudp.evaluate.pairs import episode_limit, variant_of
from gaudp.variants import VARIANTS


def seed_ranges(seeds: Iterable[int]) -> str:
    """'1000-1002, 1005, 1007-1008': sorted seeds, each run of consecutive ones as a range."""
    runs: list[list[int]] = []
    for s in sorted(set(seeds)):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs) or "none"


def variant_for(method: str) -> str:
    """A variant name ('gaudp/unify_coords') from itself or its table row label ('w/ unify coor.')."""
    for v in VARIANTS:
        if method in (v.name, v.label):
            return v.name
    known = ", ".join(v.name for v in VARIANTS)
    raise BadInputError(
        f"method {method!r} is neither a variant nor a row label; variants: {known}", field="method"
    )


def find_cell(
    cells: Sequence[Cell], task: str, method: str, plan: str | None = None, protocol: str = ""
) -> Cell:
    """The cell of `task` and `method` (a variant or a row label) under `protocol`, in `plan` where given; an
    error naming what there is when none or several match."""
    want = variant_for(method)
    of_task = [c for c in cells if c.task == task]
    if not of_task:
        tasks = ", ".join(sorted({c.task for c in cells})) or "none"
        raise BadInputError(f"no cell of task {task!r} here; tasks with cells: {tasks}", field="task")
    found = [
        c
        for c in of_task
        if variant_of(c.result) == want and c.protocol == protocol and (plan is None or c.plan == plan)
    ]
    if len(found) == 1:
        return found[0]
    listed = ", ".join(
        sorted(f"{variant_of(c.result)}{'@' + c.protocol if c.protocol else ''} ({c.plan})" for c in of_task)
    )
    if not found:
        raise BadInputError(
            f"no {want} cell of {task} under that plan and protocol; its cells: {listed}", field="method"
        )
    plans = ", ".join(sorted(c.plan for c in found))
    raise BadInputError(
        f"{want} on {task} has a cell in several plans ({plans}): pick one with --plan", field="plan"
    )


def _ledger_lines(cell: Cell) -> list[dict]:
    """The lines of the cell's plan's ledger for its task and method: its training, its reliance, and the
    evaluation under its own protocol (another protocol's job id ends in '@<protocol>')."""
    from gaudp.experiments.ledger import read_ledger_lines

    path = cell.folder.parent.parent / "ledger.jsonl"
    method = (cell.result.get("plan") or {}).get("method") or variant_of(cell.result)
    if not path.is_file():
        return []
    return [
        line
        for line in read_ledger_lines(path)
        if line.get("task") == cell.task
        and line.get("method") == method
        and str(line.get("id", "")).partition("@")[2]
        == (cell.protocol if line.get("stage") == "eval" else "")
    ]


def _median_step_s(cell: Cell) -> float | None:
    """The median per-step CPU time of the cell's training, where its work directory is on this machine (the
    metrics.jsonl of a training is not committed)."""
    from gaudp.training.metrics import MetricsLog

    run = cell.result.get("run_dir")
    rows = MetricsLog(Path(run) / "metrics.jsonl").records() if run else []
    steps = [float(r["step_cpu_s"]) for r in rows if r.get("step_cpu_s") is not None]
    return statistics.median(steps) if steps else None


def checkpoint_training(cell: Cell) -> str | None:
    """'its checkpoint trained 8,000 steps in 1.31 h of step time (results.json)': the training behind the
    evaluated checkpoint, which a plan that evaluates a fixed checkpoint has no ledger line for."""
    if (hours := cell.result.get("train_hours")) is None:
        return None
    steps = cell.result.get("train_steps")
    done = f"{int(steps):,} steps in " if steps else ""
    return f"its checkpoint trained {done}{float(hours):.2f} h of step time (results.json)"


_STAGES = {stage: i for i, stage in enumerate(("collect", "recon", "train", "eval", "reliance", "export"))}


def _compute(seconds: float) -> str:
    """'1.52 core-hours'; under three minutes' worth of an hour, 'core-minutes' (a reliance job's 10 s)."""
    return f"{seconds / 3600:.2f} core-hours" if seconds >= 180 else f"{seconds / 60:.1f} core-minutes"


def cost_lines(cell: Cell) -> list[str]:
    """'train 1.47 core-hours (8,000 steps; median step 0.61 s)', one per ledger line of the cell."""
    from gaudp.experiments.ledger import core_seconds

    out = []
    for line in sorted(
        _ledger_lines(cell), key=lambda line: _STAGES.get(str(line.get("stage")), len(_STAGES))
    ):
        extra = []
        if line.get("steps"):
            extra.append(f"{int(line['steps']):,} steps")
        if line.get("episodes"):
            extra.append(f"{int(line['episodes'])} episodes")
        if line.get("stage") == "train" and (step := _median_step_s(cell)) is not None:
            extra.append(f"median step {step:.2f} s")
        more = f" ({'; '.join(extra)})" if extra else ""
        out.append(f"{line.get('stage')} {_compute(core_seconds(line))}{more}")
    return out


def cell_card(cell: Cell, cells: Sequence[Cell], against: Sequence[str] = ()) -> list[str]:
    """The cell's facts, a line each (module docstring); `against`: variants (or row labels) to read it against
    on the same seeds beside its reference."""
    paper = "the paper has no such row" if cell.paper is None else f"paper {cell.paper} %"
    limit = episode_limit(cell.result)
    proto = f", protocol {cell.protocol}" if cell.protocol else ""
    lines = [
        f"{cell.task} · {cell.method} · {cell.plan}{proto}  ({cell.folder})",
        f"  {cell.summary()}; {paper}; {cell.sampler}; episodes end at step {limit}",
    ]
    logged = cell.logged
    if not logged:
        return [*lines, "  no episodes logged (episodes.jsonl): nothing to pair or replay"]
    failed = [e.seed for e in logged if not e.success]
    steps = [e.first_success_step for e in logged if e.success and e.first_success_step is not None]
    lines.append(f"  fails {len(failed)} of {len(logged)} seeds: {seed_ranges(failed)}")
    if steps:
        lines.append(
            f"  steps to success: median {statistics.median(steps):g}, latest {max(steps)} of {limit}"
        )
    readings = [pairing(cell, cells)]
    for method in against:
        want = variant_for(method)
        paired = pairing(cell, cells, want)
        if paired is None:
            lines.append(f"  against {want}: no cell of it on {cell.task} under this protocol shares a seed")
        elif all(paired.other is not r.other for r in readings if r is not None):
            readings.append(paired)
    lines += [f"  {r.markdown()}" for r in readings if r is not None]
    if cell.reliance is not None:
        from gaudp.evaluate.reliance import reliance_line

        lines.append(
            f"  reads (an input from another window moves its actions): {reliance_line(cell.reliance)}"
        )
    if params := cell.result.get("parameters"):
        lines.append(f"  {int(params):,} parameters")
    if trained := checkpoint_training(cell):
        lines.append(f"  {trained}")
    lines += [f"  cost in its plan's ledger: {c}" for c in cost_lines(cell)]
    lines.append(
        f"  replay a seed: `gaudp-workbench serve --results {cell.root}`, Results tab, this cell (each replay runs "
        "the cell's protocol and is checked against its logged outcome)"
    )
    return lines
