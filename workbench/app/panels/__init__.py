"""The workbench's panels, in page order: the server builds, rebinds and draws exactly these.

A new panel is one module here with a `Panel` subclass (see `base`) and one entry in PANELS. An entry is
any zero-argument callable returning a Panel, so one class can appear twice with different arguments
(functools.partial). Tabs appear in this order, and panels draw in it.
"""

from __future__ import annotations

from collections.abc import Callable

from workbench.app.panels.base import Frame, Host, Panel
from workbench.app.panels.cameras import CamerasPanel
from workbench.app.panels.compare import ComparePanel
from workbench.app.panels.dispatch import DispatchPanel
from workbench.app.panels.gaussians import GaussiansPanel
from workbench.app.panels.recon import ReconPanel
from workbench.app.panels.results import ResultsPanel
from workbench.app.panels.rollout import RolloutPanel
from workbench.app.panels.trajectories import TrajectoriesPanel

PANELS: tuple[Callable[[], Panel], ...] = (
    ResultsPanel,  # first, so the page opens on it: a table cell to its failure in two clicks
    ComparePanel,
    RolloutPanel,
    GaussiansPanel,
    DispatchPanel,
    CamerasPanel,
    ReconPanel,
    TrajectoriesPanel,
)

__all__ = ["PANELS", "Frame", "Host", "Panel"]
