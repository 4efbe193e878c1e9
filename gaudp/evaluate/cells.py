"""Evaluated cells: one results folder (`results/<plan>/<task>/<method>[@protocol]/`) per row of a results view.

A cell is what `gaudp eval` left behind (results.json and episodes.jsonl), read as the row a researcher
starts from: task, method, successes with the Wilson interval, the paper's number for the same task and
method, and its episodes with failures first, which is where "why did this fail?" begins; and, seed by seed,
against its task's GauDP cell (DP's for GauDP), where the seeds only one of the two solves are the failures
worth replaying first.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from gaudp.evaluate.result_files import find_results, protocol_of
from gaudp.evaluate.stats import PairedOutcomes, paired_outcomes
from gaudp.evaluate.tables import METHOD_ORDER, TASK_ORDER, method_name


@dataclass(frozen=True)
class Episode:
    """One logged episode: the line of episodes.jsonl a replay has to reproduce."""

    seed: int
    success: bool
    steps: int
    first_success_step: int | None

    @property
    def label(self) -> str:
        if self.success:
            return f"✓ seed {self.seed} · success at step {self.first_success_step} · {self.steps} steps"
        return f"✗ seed {self.seed} · failure · {self.steps} steps"


@dataclass(frozen=True, eq=False)
class Cell:
    """One evaluation: `folder` holds its results.json (read into `result`) and episodes.jsonl."""

    folder: Path
    result: dict
    root: Path  # the results folder it was found under (names it in the UI)

    @property
    def task(self) -> str:
        return str(self.result["task"])

    @property
    def method(self) -> str:
        """The paper's row name for this policy kind and ablation (GauDP, DP, w/ unify coor., ...)."""
        return method_name(self.result)

    @property
    def protocol(self) -> str:
        """The plan's eval protocol name ('' for the plan's main one)."""
        return protocol_of(self.result)

    @property
    def plan(self) -> str:
        return str((self.result.get("plan") or {}).get("name") or self.folder.parent.parent.name)

    @property
    def name(self) -> str:
        """A stable id: the cell's folder relative to the results folder (what a browser may send back)."""
        return (
            self.folder.relative_to(self.root).as_posix()
            if self.folder.is_relative_to(self.root)
            else str(self.folder)
        )

    @property
    def successes(self) -> int:
        return int(self.result["successes"])

    @property
    def episodes(self) -> int:
        return int(self.result["episodes"])

    @property
    def wilson(self) -> tuple[float, float]:
        lo, hi = self.result["wilson95"]
        return float(lo), float(hi)

    @property
    def paper(self) -> int | None:
        """The paper's success rate (%) for this task and method, None where the paper has no such row."""
        from gaudp.sim import TASKS

        spec = TASKS.get(self.task)
        return None if spec is None else spec.paper_success.get(self.method)

    @property
    def sampler(self) -> str:
        steps = self.result.get("inference_steps")
        return "the policy's own denoising steps" if steps is None else f"{steps} denoising steps"

    def summary(self) -> str:
        """'94/100 = 94.0 % [87.5, 97.2]' (Wilson 95 %)."""
        lo, hi = self.wilson
        return (
            f"{self.successes}/{self.episodes} = {100 * self.successes / self.episodes:.1f} % "
            f"[{100 * lo:.1f}, {100 * hi:.1f}]"
        )

    @property
    def row_label(self) -> str:
        """One short line per row (it is a button's label): method (and protocol), successes with the interval
        in whole percent, the paper's number."""
        lo, hi = self.wilson
        paper = "paper -" if self.paper is None else f"paper {self.paper}%"
        proto = f"@{self.protocol}" if self.protocol else ""
        return f"{self.method}{proto} · {self.successes}/{self.episodes} [{100 * lo:.0f}–{100 * hi:.0f}%] · {paper}"

    @cached_property
    def logged(self) -> list[Episode]:
        """The cell's episodes, failures first, each group by seed."""
        from gaudp.evaluate.episode_log import cell_episodes

        rows = cell_episodes(self.folder, self.result)
        eps = [
            Episode(
                int(r["seed"]),
                bool(r["success"]),
                int(r["steps"]),
                None if r.get("first_success_step") is None else int(r["first_success_step"]),
            )
            for r in rows
        ]
        return sorted(eps, key=lambda e: (e.success, e.seed))

    @cached_property
    def reliance(self) -> dict | None:
        """The cell's input reliance (the runner's reliance.json, in the folder of the plan's main protocol for
        this method, since it is measured once per trained policy), None where none was measured."""
        import json

        from gaudp.experiments.jobs import reliance_file

        method = (self.result.get("plan") or {}).get("method")
        path = reliance_file(self.folder.parent.parent, self.task, method) if method else None
        return json.loads(path.read_text()) if path is not None and path.is_file() else None

    def episode(self, seed: int) -> Episode | None:
        return next((e for e in self.logged if e.seed == int(seed)), None)


def _order(cell: Cell) -> tuple:
    task = TASK_ORDER.index(cell.task) if cell.task in TASK_ORDER else len(TASK_ORDER)
    return cell.plan, task, METHOD_ORDER.get(cell.method, len(METHOD_ORDER)), cell.method, cell.protocol


def find_cells(root: str | os.PathLike) -> list[Cell]:
    """Every finished evaluation under `root` (a plan's results folder or a folder of plans), in table order:
    plan, then the paper's task order, then the paper's method order, then protocol. A damaged results.json
    is skipped with a warning, so it hides no other cell."""
    root = Path(root).resolve()
    cells = [
        Cell(Path(r.pop("path")), r, root)
        for r in find_results(root, strict=False)
        if r.get("source", "policy") == "policy"
    ]
    return sorted(cells, key=_order)


@dataclass(frozen=True)
class Pairing:
    """A cell read against another on the seeds both ran: which seeds only one of them solves."""

    other: Cell
    outcomes: PairedOutcomes
    only_this: tuple[int, ...]  # seeds this cell solves and the other fails
    only_other: tuple[int, ...]

    def markdown(self) -> str:
        """One paragraph for the cell view: the discordant seeds (the ones worth replaying side by side)."""

        def seeds(s: tuple[int, ...]) -> str:
            shown = ", ".join(map(str, s[:12]))
            return f" ({shown}{', ...' if len(s) > 12 else ''})" if s else ""

        o, other = self.outcomes, self.other
        return (
            f"Against {other.method} ({other.plan}, {other.episodes} episodes) on the {o.seeds} seeds both ran: "
            f"{o.a} against {o.b}. Only this cell solves {o.only_a}{seeds(self.only_this)}, only "
            f"{other.method} {o.only_b}{seeds(self.only_other)}; exact McNemar p = {o.p_value:.2g}."
        )


def paired_reference(cell: Cell, cells: list[Cell], variant: str | None = None) -> Cell | None:
    """The cell `cell` is read against seed by seed (gaudp.evaluate.pairs, the rule RESULTS.md pairs by);
    with `variant`, that variant's cell by the same rule."""
    from gaudp.evaluate.pairs import paired_reference as reference

    return reference(cell.result, cells, lambda c: (c.result, c.folder), cell.folder, variant)


def pairing(cell: Cell, cells: list[Cell], variant: str | None = None) -> Pairing | None:
    """`cell` against paired_reference (or `variant`'s cell) on their shared seeds; None without such a cell
    or a shared seed."""
    other = paired_reference(cell, cells, variant)
    if other is None:
        return None
    mine = {e.seed: e.success for e in cell.logged}
    theirs = {e.seed: e.success for e in other.logged}
    outcomes = paired_outcomes(mine, theirs)
    if outcomes is None:
        return None
    shared = sorted(set(mine) & set(theirs))
    return Pairing(
        other,
        outcomes,
        only_this=tuple(s for s in shared if mine[s] and not theirs[s]),
        only_other=tuple(s for s in shared if theirs[s] and not mine[s]),
    )
