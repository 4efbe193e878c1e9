"""Dispatch tab: each agent's dispatched Gaussian grid, one channel at a time, from the field on show."""

from __future__ import annotations

from typing import Any

import numpy as np

from gaudp.types import EpisodeRecord
from workbench.app import views
from workbench.app.panels.base import Frame, Host, Panel


class DispatchPanel(Panel):
    label = "Dispatch"

    def settings(self, config) -> dict[str, object]:
        return {"channel": "colour"}

    def build(self, app: Host, tab: Any) -> None:
        self._gui, self._tab = app.server.gui, tab
        self.grid_images: dict[int, Any] = {}
        with tab:
            self.channel_dropdown = self._gui.add_dropdown(
                "channel", views.GRID_CHANNELS, initial_value=app.state.channel
            )

            @self.channel_dropdown.on_update
            def _(_e) -> None:
                app.request(channel=str(self.channel_dropdown.value))

            self.dispatch_md = self._gui.add_markdown("")

    def bind(self, record: EpisodeRecord) -> None:
        for h in self.grid_images.values():
            h.remove()
        blank = np.zeros((8, 8, 3), np.uint8)
        with self._tab:
            self.grid_images = {
                a: self._gui.add_image(blank, label=f"{agent} (agent {a})", format="png")
                for a, agent in enumerate(record.agent_names)
            }

    def draw(self, frame: Frame) -> None:
        state = frame.state
        grids = views.dispatched_grids(frame.field_step, len(frame.record.agent_names), state.model)
        for a, h in self.grid_images.items():
            if a in grids and state.channel in grids[a]:
                h.image = views.upscale(
                    views.grid_channel_image(grids[a][state.channel], state.channel), frame.config.image_width
                )
        self.dispatch_md.content = "" if grids else "_No dispatched grids at this step._"
