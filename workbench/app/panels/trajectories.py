"""Trajectories in the scene: the path each end effector has driven so far, the current action chunk's
path, and where each end effector is now. Scene nodes only, so no tab."""

from __future__ import annotations

from typing import Any

import numpy as np

from gaudp.types import EpisodeRecord
from workbench.app import views
from workbench.app.panels.base import Frame, Host, Panel


def _set_lines(handle, per_agent: list[np.ndarray], colors: list[np.ndarray], visible: bool) -> None:
    pts = [p for p in per_agent if len(p)]
    if not pts or not visible:
        handle.visible = False
        return
    cols = [np.broadcast_to(c, (len(p), 2, 3)) for p, c in zip(per_agent, colors, strict=True) if len(p)]
    handle.points = np.concatenate(pts).astype(np.float32)
    handle.colors = np.concatenate(cols).astype(np.uint8)
    handle.visible = True


class TrajectoriesPanel(Panel):
    def build(self, app: Host, tab: Any) -> None:
        self._scene = app.server.scene
        self._nodes: list = []

    def bind(self, record: EpisodeRecord) -> None:
        for h in self._nodes:
            h.remove()
        empty = (np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8))
        self.chunk_lines = self._scene.add_line_segments(
            "/chunks", *empty, thickness=4.0, thickness_units="screen", visible=False
        )
        self.exec_lines = self._scene.add_line_segments(
            "/executed", *empty, thickness=2.0, thickness_units="screen", visible=False
        )
        A = len(record.agent_names)
        self.ee_points = self._scene.add_point_cloud(
            "/ee",
            np.zeros((A, 3), np.float32),
            np.stack([views.agent_color(a) for a in range(A)]),
            point_size=0.02,
            point_shape="circle",
            precision="float32",
            visible=False,
        )
        self._nodes = [self.chunk_lines, self.exec_lines, self.ee_points]

    def draw(self, frame: Frame) -> None:
        t, executed, chunk = frame.t, frame.executed, frame.chunk
        ee = executed[t]
        if np.isfinite(ee).all():
            self.ee_points.points = ee.astype(np.float32)
            self.ee_points.visible = True
        _set_lines(
            self.exec_lines,
            [views.segments(executed[: t + 1, a]) for a in range(executed.shape[1])],
            frame.executed_colors,
            True,
        )
        _set_lines(
            self.chunk_lines,
            [views.segments(p) for p in chunk] if chunk is not None else [],
            frame.agent_colors,
            frame.state.show_chunks,
        )
