"""Rollout tab: the current step's status, new rollouts by seed, and the menu of saved records."""

from __future__ import annotations

from typing import Any

from workbench.app import views
from workbench.app.panels.base import Frame, Host, Panel

NO_ROLLOUTS = "_Start `serve` with --ckpt and --task to run rollouts from here._"


class RolloutPanel(Panel):
    """Where records come from. The loading itself is the server's; this tab asks for it and shows the news."""

    label = "Rollout"

    def build(self, app: Host, tab: Any) -> None:
        self._app = app
        gui = app.server.gui
        with tab:
            self.status_md = gui.add_markdown("")
            self.seed_number = gui.add_number("seed", initial_value=1000, min=0, max=2**31 - 1, step=1)
            self.rollout_button = gui.add_button("run new rollout", disabled=app.rollout_fn is None)

            @self.rollout_button.on_click
            def _(_e) -> None:
                app.start_rollout(int(self.seed_number.value))

            self.rollout_md = gui.add_markdown("" if app.rollout_fn else NO_ROLLOUTS)
            if app.records:
                self.record_dropdown = gui.add_dropdown(
                    "record", tuple(app.records), initial_value=next(iter(app.records))
                )
                self.load_button = gui.add_button("load record")

                @self.load_button.on_click
                def _(_e) -> None:
                    app.run_in_worker(self._load_selected)

    def _load_selected(self) -> None:
        self._app.load_offered(self.record_dropdown.value)

    def draw(self, frame: Frame) -> None:
        self.status_md.content = views.status_markdown(frame.record, frame.t)

    def loading(self, message: str, busy: bool) -> None:
        self.rollout_md.content = message
        self.rollout_button.disabled = busy or self._app.rollout_fn is None
