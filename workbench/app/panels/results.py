"""Results tab: every evaluation as a row, its episodes failures first, and any episode replayed onto the timeline.

Two clicks from a table cell to the failure behind it: a row (task, method, successes with the Wilson
interval, the paper's number) lists the cell's episodes; an episode replays from its seed with the cell's
checkpoint under the cell's protocol (`Host.results`, bound by `serve --results`) and becomes the page's
record. Reading the cells imports the simulator's task table, so it waits until the first frame is out.
"""

from __future__ import annotations

import threading
import time
from itertools import groupby
from typing import Any

from gaudp.types import EpisodeRecord
from workbench.app.panels.base import Frame, Host, Panel

NO_RESULTS = "_No results folder: start `serve --results DIR` (e.g. results/cpu-main) to browse evaluations._"
HOW = (
    "Each row: method · successes/episodes [95 % Wilson interval] · the paper's success rate. "
    "Click a row for its episodes (failures first), then an episode to replay it onto the timeline."
)
FIRST_FRAME_WAIT_S = 5.0  # read the cells after the first frame, or after this long without a record


def replay_markdown(record: EpisodeRecord) -> str:
    """What the page shows about a replayed episode: outcome against the log, checkpoint, protocol, cache."""
    r = record.meta.get("replay") or {}
    logged = r.get("logged") or {}
    got = (
        f"success at step {record.first_success_step()}"
        if record.success
        else f"failure, {record.meta.get('steps', record.num_steps)} steps"
    )
    was = (
        f"success at step {logged.get('first_success_step')}"
        if logged.get("success")
        else f"failure, {logged.get('steps')} steps"
    )
    verdict = "**matches the log**" if r.get("matches") else "**differs from the log**"
    proto = r.get("protocol") or {}
    from gaudp.evaluate.replay import Protocol

    how = "loaded from the cache" if r.get("cached") else "replayed"
    return "\n\n".join(
        [
            f"**Seed {record.seed} · {r.get('label', record.source)}**: {got}; logged {was}: {verdict}.",
            f"Checkpoint: {r.get('checkpoint', r.get('ckpt'))}.",
            f"Protocol: {Protocol(**{**proto, 'robustness': tuple(proto.get('robustness') or ())}).describe()}."
            if proto
            else "",
            f"_{how} in {float(r.get('seconds', 0.0)):.1f} s; cached as `{r.get('cache')}`._",
            f"To scrub it in Rerun: `gaudp-workbench record --record {r.get('cache')}` (then `rerun FILE`)."
            if r.get("cache")
            else "",
        ]
    )


def _reads_markdown(reliance: dict) -> str:
    from gaudp.evaluate.reliance import reliance_line

    return (
        "What it reads (how far its actions move when one input comes from another window): "
        f"{reliance_line(reliance)}.\n\n"
    )


class ResultsPanel(Panel):
    label = "Results"

    def build(self, app: Host, tab: Any) -> None:
        self._app, self._gui, self._tab = app, app.server.gui, tab
        self._drawn = threading.Event()
        # viser runs callbacks on a thread pool: two quick clicks on rows must not interleave their lists
        self._select_lock = threading.Lock()
        self._rows: list[Any] = []  # folders of row buttons
        self._episode_buttons: list[Any] = []
        self.cell = None
        self.row_buttons: dict[str, Any] = {}  # cell name -> its row's button
        self.episode_buttons: dict[int, Any] = {}  # seed -> its button, for the selected cell
        with tab:
            self.results_md = self._gui.add_markdown(
                NO_RESULTS
                if app.results is None
                else f"_Reading the evaluations in `{app.results.results_dir}` ..._"
            )
            self._rows_box = self._gui.add_folder("evaluations", visible=False)
            self.cell_md = self._gui.add_markdown("")
            self._failures = self._gui.add_folder("failures", visible=False)
            self._successes = self._gui.add_folder("successes", visible=False, expand_by_default=False)
            self.replay_md = self._gui.add_markdown("")
        if app.results is not None:
            self.loader = threading.Thread(target=self._load_rows, name="workbench-results", daemon=True)
            self.loader.start()

    # ------------------------------------------------------------------------------------------ rows
    def _load_rows(self) -> None:
        if self._drawn.wait(FIRST_FRAME_WAIT_S):
            time.sleep(
                self._app.config.fk_delay_s
            )  # this panel draws first: let the rest of the frame go out
        try:
            self.show_rows(self._app.results.cells())
        except Exception as e:  # noqa: BLE001 - shown in the page; the app keeps serving
            self.results_md.content = (
                f"Could not read `{self._app.results.results_dir}`: `{type(e).__name__}: {e}`"
            )

    def show_rows(self, cells: list) -> None:
        """One folder per plan and task, one button per evaluation."""
        for h in self._rows:
            h.remove()
        self._rows, self.row_buttons = [], {}
        where = self._app.results.shown(self._app.results.results_dir)
        if not cells:
            self.results_md.content = f"_No evaluations (results.json) under `{where}`._"
            return
        self.results_md.content = f"**{len(cells)} evaluations** in `{where}`. {HOW}"
        with self._rows_box:
            for (plan, task), group in groupby(cells, key=lambda c: (c.plan, c.task)):
                folder = self._gui.add_folder(f"{plan} · {task}")
                self._rows.append(folder)
                with folder:
                    for cell in group:
                        button = self._gui.add_button(
                            cell.row_label, hint=f"{cell.summary()} · {cell.sampler}"
                        )
                        button.on_click(lambda _e, c=cell: self.select(c))
                        self.row_buttons[cell.name] = button
        self._rows_box.visible = True

    # ------------------------------------------------------------------------------------- a cell
    def select(self, cell) -> None:
        """Show the cell's summary and its episodes, failures first; each episode is a button that opens it."""
        with self._select_lock:  # the last click's cell, whole
            self._select(cell)

    def _select(self, cell) -> None:
        for h in self._episode_buttons:
            h.remove()
        self._episode_buttons, self.episode_buttons, self.cell = [], {}, cell
        paper = "the paper has no such row" if cell.paper is None else f"paper {cell.paper} %"
        try:
            ckpt = self._app.results.checkpoint(cell).describe(self._app.results.root)
        except Exception as e:  # noqa: BLE001 - the episodes are still worth listing
            ckpt = f"none found ({e})"
        fails = [e for e in cell.logged if not e.success]
        try:
            reads = "" if cell.reliance is None else _reads_markdown(cell.reliance)
        except Exception as e:  # noqa: BLE001 - the rest of the cell is still worth showing
            reads = f"What it reads: could not read its reliance.json (`{type(e).__name__}: {e}`).\n\n"
        try:
            from gaudp.evaluate.cells import pairing

            paired = pairing(cell, self._app.results.cells())
        except Exception as e:  # noqa: BLE001 - the rest of the cell is still worth showing
            paired, against = None, f"Could not pair it seed by seed (`{type(e).__name__}: {e}`).\n\n"
        else:
            against = "" if paired is None else paired.markdown() + "\n\n"
        try:
            from gaudp.evaluate.cell_card import checkpoint_training, cost_lines

            costs = cost_lines(cell)
            trained = checkpoint_training(cell)
        except Exception as e:  # noqa: BLE001 - the rest of the cell is still worth showing
            costs, trained = [f"could not read its plan's ledger (`{type(e).__name__}: {e}`)"], None
        cost = f"Cost (its plan's ledger): {'; '.join(costs)}.\n\n" if costs else ""
        cost += f"{trained[0].upper()}{trained[1:]}.\n\n" if trained else ""
        solved_by_other = set() if paired is None else set(paired.only_other)
        self.cell_md.content = (
            f"**{cell.method} on {cell.task}** ({cell.plan}{', protocol ' + cell.protocol if cell.protocol else ''}): "
            f"{cell.summary()}, {paper}; {cell.sampler}.\n\nCheckpoint: {ckpt}.\n\n{reads}{against}{cost}"
            f"{len(fails)} failures, {len(cell.logged) - len(fails)} successes: click one to replay it"
            + (f" (a failure {paired.other.method} solves is marked)." if solved_by_other else ".")
        )
        for folder, episodes in (
            (self._failures, fails),
            (self._successes, [e for e in cell.logged if e.success]),
        ):
            folder.visible = bool(episodes)
            with folder:
                for ep in episodes:
                    label = ep.label + (
                        f" · {paired.other.method} solves it" if ep.seed in solved_by_other else ""
                    )
                    button = self._gui.add_button(label, color=None if ep.success else "red")
                    button.on_click(lambda _e, c=cell, s=ep.seed: self.open(c, s))
                    self._episode_buttons.append(button)
                    self.episode_buttons[ep.seed] = button

    def open(self, cell, seed: int) -> threading.Thread | None:
        """Replay episode `seed` of `cell` in the background worker and show it on the timeline."""

        def work() -> None:
            self.replay_md.content = (
                f"_Replaying seed {seed} of {cell.method} ({cell.plan}) ... a replay runs the "
                "episode again (one to three minutes for a 500-step failure on this CPU); "
                "a cached one loads in seconds._"
            )
            try:
                rep = self._app.results.open(cell, seed)
                self._app.set_record(rep.record)
            except Exception as e:  # noqa: BLE001 - shown in the page; the server keeps running
                self.replay_md.content = f"Could not replay seed {seed}: `{type(e).__name__}: {e}`"
                return
            self.replay_md.content = replay_markdown(rep.record)

        thread = self._app.run_in_worker(work)
        if thread is None:
            self.replay_md.content = "_Another replay or rollout is running; try again when it is done._"
        return thread

    # ------------------------------------------------------------------------------------ the page
    def bind(self, record: EpisodeRecord) -> None:
        if (record.meta.get("replay") or {}).get("logged") is None:
            self.replay_md.content = ""

    def draw(self, frame: Frame) -> None:
        self._drawn.set()
