"""Gaussians tab: the reconstructed field as one splat node, and the switches for what the 3-D scene shows.

The node is replaced in place, and only when the field or a display option changes: a new field costs
32 bytes per Gaussian over the websocket, so the last few are cached (AppConfig.cache_fields).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

from gaudp.types import EpisodeRecord
from workbench.app import views
from workbench.app.panels.base import Frame, Host, Panel

CROP_HINT = "hide Gaussians outside the table's workspace box (floor and background pixels land metres away)"


class GaussiansPanel(Panel):
    """Owns the scene switches too (frustums, chunks): they sit in this tab, the other panels read them."""

    label = "Gaussians"

    def settings(self, config) -> dict[str, object]:
        return {
            "model": views.DEFAULT_MODEL,
            "opacity_min": 0.05,
            "color_by": "rgb",
            "crop_workspace": config.crop_workspace,
            "show_frustums": True,
            "show_chunks": True,
        }

    def build(self, app: Host, tab: Any) -> None:
        self._app = app
        self._splat_cache: OrderedDict = OrderedDict()
        self._splat_key = None
        self.splats = None
        gui, state = app.server.gui, app.state
        with tab:
            self.model_dropdown = gui.add_dropdown("model", (state.model,), initial_value=state.model)

            @self.model_dropdown.on_update
            def _(_e) -> None:
                app.request(model=str(self.model_dropdown.value))

            self.opacity_slider = gui.add_slider(
                "opacity ≥", min=0.0, max=1.0, step=0.01, initial_value=state.opacity_min
            )

            @self.opacity_slider.on_update
            def _(_e) -> None:
                app.request(opacity_min=float(self.opacity_slider.value))

            self.color_dropdown = gui.add_dropdown("colour by", ("rgb", "view"), initial_value=state.color_by)

            @self.color_dropdown.on_update
            def _(_e) -> None:
                app.request(color_by=str(self.color_dropdown.value))

            self.crop_checkbox = gui.add_checkbox(
                "crop to workspace", initial_value=state.crop_workspace, hint=CROP_HINT
            )

            @self.crop_checkbox.on_update
            def _(_e) -> None:
                app.request(crop_workspace=bool(self.crop_checkbox.value))

            self.frustum_checkbox = gui.add_checkbox("camera frustums", initial_value=state.show_frustums)

            @self.frustum_checkbox.on_update
            def _(_e) -> None:
                app.request(show_frustums=bool(self.frustum_checkbox.value))

            self.chunk_checkbox = gui.add_checkbox("action chunks", initial_value=state.show_chunks)

            @self.chunk_checkbox.on_update
            def _(_e) -> None:
                app.request(show_chunks=bool(self.chunk_checkbox.value))

            self.gaussian_md = gui.add_markdown("")

    def bind(self, record: EpisodeRecord) -> None:
        if self.splats is not None:
            self.splats.remove()
            self.splats = None
        self._splat_cache.clear()
        self._splat_key = None
        models = views.all_model_names(record) or [views.DEFAULT_MODEL]
        model = self._app.state.model if self._app.state.model in models else models[-1]
        self.model_dropdown.options = tuple(models)
        self.model_dropdown.value = model  # its callback puts the model into the view state

    def draw(self, frame: Frame) -> None:
        state, record, gi = frame.state, frame.record, frame.field_index
        if gi >= 0:
            key, (c, cov, rgb, op) = self._splat_arrays(frame)
            if key != self._splat_key:
                if len(c) == 0:  # e.g. the crop leaves nothing: show nothing
                    if self.splats is not None:
                        self.splats.visible = False
                elif self.splats is None:
                    self.splats = self._app.server.scene.add_gaussian_splats("/gaussians", c, cov, rgb, op)
                else:
                    self.splats.set_gaussians(c, cov, rgb, op)
                    self.splats.visible = True
                self._splat_key = key
            crop = ", cropped to the workspace" if state.crop_workspace else ""
            self.gaussian_md.content = (
                f"{len(c):,} Gaussians shown (field from step {record.steps[gi].step}, "
                f"model `{state.model}`{crop})"
            )
        elif self.splats is not None:
            self.splats.visible = False
            self._splat_key = None
            self.gaussian_md.content = "_No Gaussians up to this step._"

    def _splat_arrays(self, frame: Frame):
        state, config, gi = frame.state, frame.config, frame.field_index
        key = (gi, state.model, round(state.opacity_min, 4), state.color_by, state.crop_workspace)
        if key in self._splat_cache:
            self._splat_cache.move_to_end(key)
            return key, self._splat_cache[key]
        s = frame.record.steps[gi]
        models = views.models_at(s)
        g = models.get(state.model) or next(iter(models.values()))
        arrays = views.splat_arrays(
            g,
            s.gaussians_frame_world_from,
            state.opacity_min,
            state.color_by,
            views.view_ids(g, s.info),
            config.max_gaussians,
            views.WORKSPACE_BOUNDS if state.crop_workspace else None,
        )
        if config.cache_fields:
            self._splat_cache[key] = arrays
            while len(self._splat_cache) > config.cache_fields:
                self._splat_cache.popitem(last=False)
        return key, arrays
