"""Cameras: each task camera as a frustum in the scene and as an image in the Cameras tab, both with the
executed path (dim) and the current chunk (bright) projected onto the camera's picture.

A frustum's picture is an opaque plane in the 3-D view, so it is drawn small (AppConfig.frustum_scale) and a
switch in this tab takes the pictures off the frustums altogether, leaving their outlines."""

from __future__ import annotations

from typing import Any

import numpy as np

from gaudp.types import EpisodeRecord
from workbench.app import views
from workbench.app.panels.base import Frame, Host, Panel


def _wxyz(R: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(R, dtype=np.float64)).wxyz


class CamerasPanel(Panel):
    label = "Cameras"

    def settings(self, config) -> dict[str, object]:
        return {"frustum_images": True}

    def build(self, app: Host, tab: Any) -> None:
        self._server, self._tab, self._config = app.server, tab, app.config
        self.frustums: dict[str, Any] = {}
        self.camera_images: dict[str, Any] = {}
        with tab:
            self.frustum_image_checkbox = app.server.gui.add_checkbox(
                "pictures on frustums",
                initial_value=app.state.frustum_images,
                hint="each camera's picture on its frustum in the 3-D view (off: outlines only)",
            )

            @self.frustum_image_checkbox.on_update
            def _(_e) -> None:
                app.request(frustum_images=bool(self.frustum_image_checkbox.value))

    def bind(self, record: EpisodeRecord) -> None:
        for h in [*self.frustums.values(), *self.camera_images.values()]:
            h.remove()
        self.frustums, self.camera_images = {}, {}
        blank = np.zeros((8, 8, 3), np.uint8)
        for name, cam in record.cameras.items():
            K, T = np.asarray(cam.K), np.asarray(cam.world_from_cam)
            self.frustums[name] = self._server.scene.add_camera_frustum(
                f"/cams/{name}",
                fov=float(2 * np.arctan(cam.height / (2 * K[1, 1]))),
                aspect=cam.width / cam.height,
                scale=self._config.frustum_scale,
                wxyz=_wxyz(T[:3, :3]),
                position=T[:3, 3],
                image=blank,
                format="jpeg",
                color=(90, 90, 90),
                thickness=2.0,
                thickness_units="screen",
            )
        with self._tab:
            for name in record.cameras:
                self.camera_images[name] = self._server.gui.add_image(blank, label=name, format="jpeg")

    def draw(self, frame: Frame) -> None:
        state, t, chunk = frame.state, frame.t, frame.chunk
        dim, bright = frame.executed_colors, frame.agent_colors
        for name, cam in frame.record.cameras.items():
            img = frame.step.rgb.get(name)
            if img is None:
                continue
            paths = [views.project_path(cam, frame.executed[: t + 1, a]) for a in range(len(dim))]
            cols = list(dim)
            if chunk is not None and state.show_chunks:
                paths += [views.project_path(cam, p) for p in chunk]
                cols += bright
            over = views.draw_paths(img, paths, cols, thickness=max(1, img.shape[1] // 160))
            self.frustums[name].image = over if state.frustum_images else None
            self.frustums[name].visible = state.show_frustums
            self.camera_images[name].image = views.upscale(over, frame.config.image_width)
