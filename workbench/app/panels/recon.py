"""Recon tab: the record's reconstruction check (inputs, ground truth, each model's renders, metrics).

It describes the whole record, not a step, so everything happens when a record comes in.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gaudp.types import EpisodeRecord
from workbench.app import views
from workbench.app.panels.base import Host, Panel


class ReconPanel(Panel):
    label = "Recon"

    def build(self, app: Host, tab: Any) -> None:
        self._gui, self._tab, self._config = app.server.gui, tab, app.config
        self.recon_images: list = []
        with tab:
            self.recon_md = self._gui.add_markdown("")

    def bind(self, record: EpisodeRecord) -> None:
        for h in self.recon_images:
            h.remove()
        self.recon_images = []
        recon = record.meta.get("recon") or {}
        groups = [("input", recon.get("inputs") or {}), ("GT", recon.get("gt") or {})]
        groups += [(f"render {m}", imgs) for m, imgs in (recon.get("renders") or {}).items()]
        with self._tab:
            for label, imgs in groups:
                for cam, img in imgs.items():
                    self.recon_images.append(
                        self._gui.add_image(
                            views.upscale(np.asarray(img), self._config.image_width), label=f"{label}: {cam}"
                        )
                    )
        self.recon_md.content = views.recon_markdown(record)
