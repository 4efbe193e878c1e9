"""The panel protocol: what one part of the page does, and what the server gives it to do it with.

A panel builds its controls (each next to its callback), reacts to a newly loaded record, and draws one
timeline step. The server owns the rest: the shared view state, the timeline and playback, the render
thread, and record loading. It calls every panel in `workbench.app.panels.PANELS` order, so a panel never
needs another panel, only the shared state (whose settings any panel may read) and the `Host` calls below.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from gaudp.types import EpisodeRecord, StepRecord
from workbench.app import views
from workbench.app.view_state import ViewState

if TYPE_CHECKING:
    from workbench.app.replays import ResultsSource
    from workbench.app.server import AppConfig


class Host(Protocol):
    """The server as a panel sees it. Panels change the picture only through `request` and records only
    through `set_record` (or the loaders below, which report back through `Panel.loading`)."""

    server: Any  # the viser server: .gui and .scene
    config: AppConfig
    state: ViewState
    record: EpisodeRecord | None
    records: dict[str, Path]  # menu name -> a file the user allowed
    rollout_fn: Callable[[int], EpisodeRecord] | None
    results: ResultsSource | None  # evaluated cells and their replays (serve --results); None without

    def request(self, **changes: object) -> None:
        """Change view settings (or `step`) and wake the renderer."""

    def goto(self, step: int) -> None:
        """Move the shared timeline."""

    def set_record(self, record: EpisodeRecord) -> None:
        """Show another record: every panel rebinds, the timeline goes back to 0."""

    def run_in_worker(self, fn: Callable[[], None]) -> threading.Thread | None:
        """Run fn off the GUI threads; one background job at a time (None while another runs)."""

    def start_rollout(self, seed: int) -> threading.Thread | None:
        """A new episode from rollout_fn(seed), shown when done."""

    def load_offered(self, name: str) -> None:
        """The record the menu offers under `name`; any other name is refused."""


@dataclass(frozen=True)
class Frame:
    """One step to draw, with the per-record data more than one panel uses (computed once per record)."""

    record: EpisodeRecord
    t: int  # index into record.steps
    state: ViewState
    config: AppConfig
    field_index: int  # latest step at or before t that holds Gaussians; -1 if none
    executed: np.ndarray  # (T, A, 3) world TCP path over the whole record, NaN where unknown
    chunk: np.ndarray | None  # (A, Ta, 3) path of the latest predicted chunk; None without one (or before FK)

    @property
    def step(self) -> StepRecord:
        return self.record.steps[self.t]

    @property
    def field_step(self) -> StepRecord:
        """The step whose Gaussians (and dispatched grids) are on show."""
        return self.record.steps[self.field_index] if self.field_index >= 0 else self.step

    @property
    def agent_colors(self) -> list[np.ndarray]:
        """Each agent's colour, as its current chunk is drawn."""
        return [views.agent_color(a) for a in range(len(self.record.agent_names))]

    @property
    def executed_colors(self) -> list[np.ndarray]:
        """Dimmer agent colours for the path already driven, so the chunk ahead stands out."""
        return [c // 2 + 60 for c in self.agent_colors]


class Panel:
    """One unit of the page. Subclasses override the hooks they need; each hook defaults to nothing.

    `label` names the panel's tab (unique across panels); a panel with label None gets no tab and adds
    only scene nodes. A panel that keeps a second record of its own (a side-by-side comparison, a results
    browser's selection) loads it through `Host.run_in_worker` and draws it at `Frame.t`.
    """

    label: str | None = None

    def settings(self, config: AppConfig) -> Mapping[str, object]:
        """The view settings this panel owns, with their initial values (names unique across panels)."""
        return {}

    def build(self, app: Host, tab: Any) -> None:
        """Add the controls (inside `tab`, viser's tab handle; None without a label) and their callbacks."""

    def bind(self, record: EpisodeRecord) -> None:
        """A new record is in: replace per-record handles and caches. The renderer waits meanwhile."""

    def draw(self, frame: Frame) -> None:
        """Show frame.t. Runs on the render thread inside server.atomic(), after the previous draw."""

    def loading(self, message: str, busy: bool) -> None:
        """News from record loading: a rollout began (busy) or ended, a menu record loaded or failed."""
