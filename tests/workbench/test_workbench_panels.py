"""The panel protocol: every registered panel builds, rebinds and draws with only what `Host` and `Frame`
give it, and the panels do not collide (tabs, view settings, scene nodes, the names app.<name> resolves).

Each panel runs against a stub host, not the Workbench, so a panel that reaches into the server or into
another panel fails here even when the full app happens to provide what it reached for.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.records import analytic_record
from workbench.app import views
from workbench.app.boot import make_server
from workbench.app.panels import PANELS, Frame, Panel
from workbench.app.panels.gaussians import GaussiansPanel
from workbench.app.server import AppConfig, start_server
from workbench.app.view_state import ViewState


class StubHost:
    """Host for one panel: a real viser server, the shared state, and the loader calls, recorded."""

    def __init__(self, server, state: ViewState) -> None:
        self.server, self.state, self.config = server, state, AppConfig(image_width=32)
        self.record, self.records, self.rollout_fn, self.results = None, {}, None, None
        self.calls: list[tuple] = []

    def request(self, **changes) -> None:
        self.state = self.state.with_changes(**changes)

    def goto(self, step: int) -> None:
        self.request(step=step)

    def set_record(self, record) -> None:
        self.record = record

    def run_in_worker(self, fn):
        fn()

    def start_rollout(self, seed: int):
        self.calls.append(("start_rollout", seed))

    def load_offered(self, name: str) -> None:
        self.calls.append(("load_offered", name))


def _frames(record, state: ViewState, config: AppConfig):
    """Every step, with finite executed and chunk paths (the record's own need kinematics to compute)."""
    T, A = record.num_steps, len(record.agent_names)
    executed = np.stack(
        [np.linspace([-0.3 + 0.2 * a, 0.0, 0.1], [0.1 * a, 0.2, 0.3], T) for a in range(A)], 1
    )
    field = views.gaussian_steps(record)
    for t in range(T):
        chunk = executed[t][:, None] + np.linspace(0.0, 0.1, 4)[None, :, None] if t % 2 == 0 else None
        yield Frame(record, t, state, config, int(field[t]), executed, chunk)


def _own_names(panel: Panel) -> set[str]:
    """What app.<name> may resolve to this panel: its public attributes, less the hooks every panel has."""
    return {n for n in vars(panel) if not n.startswith("_")} | {
        n for n in dir(type(panel)) if not n.startswith("_") and not hasattr(Panel, n)
    }


def protocol_problems(factories) -> list[str]:
    """Run each panel through build, bind, draw (every step), rebind and draw again; say what went wrong."""
    problems: list[str] = []
    panels = [make() for make in factories]
    labels = [p.label for p in panels if p.label is not None]
    if len(labels) != len(set(labels)):
        problems.append(f"tab labels repeat: {labels}")
    try:
        state = ViewState.declared((type(p).__name__, p.settings(AppConfig())) for p in panels)
    except ValueError as e:
        return [*problems, str(e)]
    server = make_server(port=0)
    nodes = server.scene._handle_from_node_name  # viser's scene registry, name -> handle
    owner_of_node: dict[str, str] = {}
    owner_of_name: dict[str, str] = {}
    try:
        for panel in panels:
            who = type(panel).__name__
            host = StubHost(server, state)
            tab = server.gui.add_tab_group().add_tab(panel.label) if panel.label else None
            try:
                before = set(nodes)
                panel.build(host, tab)
                sizes = []
                for A in (2, 3, 3):  # a new agent count, then the same shape again
                    record = analytic_record(T=5, A=A, every=2, seed=A)
                    panel.bind(record)
                    sizes.append((len(nodes), len(tab._children) if tab is not None else 0))
                    for frame in _frames(record, host.state, host.config):
                        panel.draw(frame)
                panel.loading("a rollout is running", True)
                panel.loading("done", False)
            except Exception as e:  # noqa: BLE001 - reported with the panel's name
                problems.append(f"{who}: {type(e).__name__}: {e}")
                continue
            if sizes[1] != sizes[2]:
                problems.append(f"{who}: rebinding to a record of the same shape left handles behind {sizes}")
            for name in set(nodes) - before:
                if name in owner_of_node:
                    problems.append(f"{who}: scene node {name} is also {owner_of_node[name]}'s")
                owner_of_node[name] = who
            for name in _own_names(panel):
                if name in owner_of_name:
                    problems.append(f"{who}: app.{name} would be ambiguous (also {owner_of_name[name]}'s)")
                owner_of_name[name] = who
    finally:
        server.stop()
    return problems


def test_every_registered_panel_keeps_the_protocol():
    assert all(isinstance(make(), Panel) for make in PANELS)
    assert protocol_problems(PANELS) == []


class _Clash(Panel):
    """Breaks every rule the check looks for."""

    label = "Gaussians"

    def settings(self, config):
        return {"model": "mine"}

    def build(self, app, tab) -> None:
        self._scene, self.model_dropdown = app.server.scene, None
        self._n = 0

    def bind(self, record) -> None:
        self._n += 1
        self._scene.add_frame(f"/leak{self._n}")

    def draw(self, frame) -> None:
        raise RuntimeError("cannot draw")


class _Leaky(_Clash):
    label = "Leaky"

    def settings(self, config):
        return {}

    def draw(self, frame) -> None:
        pass


class _Stranger(Panel):
    """Reaches for the server's own timeline slider, which the Host does not offer."""

    def build(self, app, tab) -> None:
        self._slider = app.step_slider


def test_the_check_catches_broken_panels():
    found = protocol_problems([GaussiansPanel, _Clash])
    assert any("tab labels repeat" in p for p in found) and any("'model'" in p for p in found)
    found = protocol_problems([GaussiansPanel, _Leaky, _Stranger])
    assert any("_Leaky: rebinding" in p for p in found), found
    assert any("_Leaky: app.model_dropdown would be ambiguous" in p for p in found), found
    assert any(p.startswith("_Stranger: AttributeError") for p in found), found


def test_app_is_the_registered_panels_in_order():
    server, app = start_server(analytic_record(T=3, A=2), port=0, config=AppConfig(image_width=32))
    try:
        app.wait_idle()
        assert [type(p) for p in app.panels] == list(PANELS)
        assert app.splats is app.panels[[type(p) for p in app.panels].index(GaussiansPanel)].splats
        names = set(server.scene._handle_from_node_name)
        assert {"/grid", "/gaussians", "/chunks", "/executed", "/ee"} <= names
        assert {f"/cams/{c}" for c in app.record.cameras} <= names
        with pytest.raises(AttributeError, match="no_such_handle"):
            app.no_such_handle  # noqa: B018
    finally:
        app.close()
        server.stop()
