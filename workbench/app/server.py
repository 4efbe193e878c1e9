"""The workbench server: one viser scene + GUI that replays an EpisodeRecord on a shared timeline.

The page is made of panels (workbench.app.panels), each building its controls, rebinding to a new record
and drawing a step; this module keeps what they share: the view state, the timeline and playback, the
render thread and record loading. Handles are created once and updated in place. GUI callbacks only
change the `ViewState` and wake a single render thread, which draws the newest requested state
(scrubbing coalesces instead of queueing, and concurrent callbacks from viser's thread pool cannot
interleave half-drawn steps).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaudp.config import register_presets
from gaudp.errors import BadInputError, GaudpError
from gaudp.types import EpisodeRecord
from workbench.app import kinematics, views
from workbench.app.boot import make_server
from workbench.app.panels import PANELS, Frame, Panel
from workbench.app.record_io import load_record
from workbench.app.replays import ResultsSource
from workbench.app.view_state import ViewState

RolloutFn = Callable[[int], EpisodeRecord]


@dataclass
class AppConfig:
    """Display budget. max_gaussians caps what is sent per step (32 B each over the websocket)."""

    image_width: int = 256
    max_gaussians: int | None = 200_000
    play_fps: float = 10.0
    frustum_scale: float = 0.06  # metres; small, so a frustum's picture does not hide the field behind it
    cache_fields: int = 8
    fk_delay_s: float = 1.0  # chunk overlays' kinematics load this long after the first frame
    crop_workspace: bool = True  # start with Gaussians outside views.WORKSPACE_BOUNDS hidden (a GUI toggle)

    def __post_init__(self) -> None:
        if not 16 <= self.image_width <= 2048:
            raise BadInputError(f"AppConfig.image_width: expected 16..2048, got {self.image_width}")
        if self.max_gaussians is not None and self.max_gaussians < 1:
            raise BadInputError(f"AppConfig.max_gaussians: expected >= 1 or None, got {self.max_gaussians}")
        if not 0.1 <= self.play_fps <= 60:
            raise BadInputError(f"AppConfig.play_fps: expected 0.1..60, got {self.play_fps}")
        if self.cache_fields < 0:
            raise BadInputError(f"AppConfig.cache_fields: expected >= 0, got {self.cache_fields}")


register_presets(
    AppConfig,
    {
        "tiny": AppConfig(image_width=128, max_gaussians=20_000),
        "cpu": AppConfig(),
        "paper": AppConfig(image_width=320, max_gaussians=1_000_000),
    },
)


def _holds(panel: Panel, name: str) -> bool:
    """Whether `name` is this panel's own (a control, a handle, a method), not a hook every panel has."""
    return name in vars(panel) or (hasattr(type(panel), name) and not hasattr(Panel, name))


class Workbench:
    """The app. `record` may be None (empty page until a rollout or a menu load delivers one).

    rollout_fn(seed) -> EpisodeRecord is injected by the CLI (the app never imports the simulator);
    `records` maps menu names to files the user allowed (a name is all the browser can send).
    The page is the panels in `workbench.app.panels.PANELS`; this class keeps what they share: the view
    state, the timeline and playback, the render thread and record loading.
    """

    def __init__(
        self,
        server,
        record: EpisodeRecord | None = None,
        *,
        rollout_fn: RolloutFn | None = None,
        config: AppConfig | None = None,
        records: dict[str, Path] | None = None,
        results: ResultsSource | None = None,
    ) -> None:
        self.server = server
        self.config = config or AppConfig()
        self.rollout_fn = rollout_fn
        self.records = dict(records or {})
        self.results = results
        self.record: EpisodeRecord | None = None
        self.panels: tuple[Panel, ...] = tuple(make() for make in PANELS)
        self.state = ViewState.declared((type(p).__name__, p.settings(self.config)) for p in self.panels)
        self._cv = threading.Condition()
        self._requested = 0
        self._rendered = 0
        self._render_error: BaseException | None = None
        self._closed = False
        self._field_index = np.zeros(0, np.int64)  # per step: the step whose Gaussians are on show
        self._paths: kinematics.RecordPaths | None = None
        self.last_render_s = 0.0
        self._playing = threading.Event()
        self._worker: threading.Thread | None = None
        self._worker_lock = threading.Lock()
        self._fk_thread: threading.Thread | None = None  # loads the Panda kinematics after the first frame
        self._build_gui()
        self._render_thread = threading.Thread(target=self._render_loop, name="workbench-render", daemon=True)
        self._render_thread.start()
        threading.Thread(target=self._play_loop, name="workbench-play", daemon=True).start()
        if record is not None:
            self.set_record(record)

    def __getattr__(self, name: str):
        """A panel's control or handle reads as app.<name> (app.splats, app.seed_number) when exactly one
        panel holds that name; callers need not know which panel draws what."""
        holders = [p for p in self.__dict__.get("panels", ()) if _holds(p, name)]
        if len(holders) == 1:
            return getattr(holders[0], name)
        held = f" (held by {', '.join(type(p).__name__ for p in holders)})" if holders else ""
        raise AttributeError(f"Workbench has no attribute {name!r}{held}")

    # ------------------------------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui, scene = self.server.gui, self.server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, plane="xy", position=(0, 0, -0.001))
        gui.configure_theme(control_width="large")
        self.title = gui.add_markdown("**GauDP workbench**: no record loaded")
        with gui.add_folder("Timeline"):
            self.step_slider = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)

            @self.step_slider.on_update
            def _(_e) -> None:
                self.request(step=int(self.step_slider.value))

            self.prev_button = gui.add_button("◀ prev")

            @self.prev_button.on_click
            def _(_e) -> None:
                self.goto(self.state.step - 1)

            self.next_button = gui.add_button("next ▶")

            @self.next_button.on_click
            def _(_e) -> None:
                self.goto(self.state.step + 1)

            self.play_checkbox = gui.add_checkbox("play", initial_value=False)

            @self.play_checkbox.on_update
            def _(_e) -> None:
                self._playing.set() if self.play_checkbox.value else self._playing.clear()

            self.fps_slider = gui.add_slider(
                "fps", min=1, max=30, step=1, initial_value=int(self.config.play_fps)
            )
            self.fail_button = gui.add_button("jump to failure", color="red")

            @self.fail_button.on_click
            def _(_e) -> None:
                self.jump_to_failure()

            self.success_button = gui.add_button("jump to success", color="green")

            @self.success_button.on_click
            def _(_e) -> None:
                self.jump_to_success()

        tabs = gui.add_tab_group()
        for panel in self.panels:
            panel.build(self, tabs.add_tab(panel.label) if panel.label else None)

    # ------------------------------------------------------------------------------------- controls
    def goto(self, step: int) -> None:
        """Move the shared timeline (the slider's callback does the rest)."""
        if self.record is None:
            return
        self.step_slider.value = int(np.clip(step, 0, self.record.num_steps - 1))

    def jump_to_failure(self) -> None:
        if self.record is not None and (t := views.failure_step(self.record)) is not None:
            self.goto(t)

    def jump_to_success(self) -> None:
        if self.record is not None and (t := self.record.first_success_step()) is not None:
            self.goto(next(i for i, s in enumerate(self.record.steps) if s.step == t))

    def request(self, **changes: object) -> None:
        """Replace the view state with `changes` applied and wake the renderer (GUI callbacks call this)."""
        with self._cv:
            self.state = self.state.with_changes(**changes)
            self._requested += 1
            self._cv.notify_all()

    def wait_idle(self, timeout: float = 30.0, overlays: bool = True) -> None:
        """Block until everything requested so far is drawn (tests, benchmarks, screenshots).

        overlays=False returns once a frame is out even if the chunk overlays still wait for kinematics
        (what `serve` reports as its first frame); True also waits for that redraw.
        """
        deadline = time.monotonic() + timeout
        if overlays and self._fk_thread is not None:
            self._fk_thread.join(max(0.0, deadline - time.monotonic()))
        with self._cv:
            while self._rendered < self._requested:
                if not self._cv.wait(max(0.0, deadline - time.monotonic())):
                    raise TimeoutError("workbench render did not finish in time")
        if self._render_error is not None:
            err, self._render_error = self._render_error, None
            raise err

    def close(self) -> None:
        self._playing.clear()
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def _play_loop(self) -> None:
        while not self._closed:
            if not self._playing.wait(0.2) or self.record is None:
                continue
            self.goto((self.state.step + 1) % self.record.num_steps)
            time.sleep(1.0 / max(1, self.fps_slider.value))

    # -------------------------------------------------------------------------------------- records
    def set_record(self, record: EpisodeRecord) -> None:
        """Swap in a record: every panel rebinds its per-record handles, the timeline goes back to 0."""
        if record.num_steps == 0:
            raise BadInputError("record: it has no steps to show")
        with self._cv:  # hold off the renderer while handles change
            self.record = record
            self._field_index = views.gaussian_steps(record)
            self._paths = kinematics.RecordPaths(record)
            if self._paths.wants_fk:
                self._warm_fk()  # the executed path fills in after the first frame
            for panel in self.panels:
                panel.bind(record)
            self.step_slider.max = max(1, record.num_steps - 1)
            self.fail_button.disabled = views.failure_step(record) is None
            self.success_button.disabled = record.first_success_step() is None
            self.title.content = (
                f"**GauDP workbench**: {record.task}, seed {record.seed}, {record.source}, "
                f"{record.num_steps} steps, {'success' if record.success else 'failure'}"
            )
            self.state = self.state.with_changes(step=0)
            self._requested += 1
            self._cv.notify_all()
        self.step_slider.value = 0

    def run_in_worker(self, fn: Callable[[], None]) -> threading.Thread | None:
        """Run fn in the one background worker; None (and fn not run) while an earlier job still runs."""
        with self._worker_lock:  # two clicks at once (viser runs callbacks on a thread pool) start one job
            if self._worker is not None and self._worker.is_alive():
                return None
            self._worker = threading.Thread(target=fn, name="workbench-worker", daemon=True)
            self._worker.start()
            return self._worker

    def start_rollout(self, seed: int) -> threading.Thread | None:
        """Run rollout_fn(seed) in the worker; the page stays live and shows the result when done."""
        if self.rollout_fn is None:
            self._announce("_No rollout source configured._")
            return None

        def work() -> None:
            self._announce(f"Running rollout, seed {seed} ...", busy=True)
            t0 = time.perf_counter()
            try:
                record = self.rollout_fn(seed)
                self.set_record(record)
                news = (
                    f"Rollout seed {seed}: {'success' if record.success else 'failure'}, "
                    f"{record.num_steps} steps, {time.perf_counter() - t0:.1f} s"
                )
                if note := record.meta.get("rollout_note"):  # which protocol ran, against the table's log
                    news += f"\n\n{note}"
            except Exception as e:  # shown in the page; the server keeps running
                news = f"Rollout seed {seed} failed: `{type(e).__name__}: {e}`"
            self._announce(news)

        return self.run_in_worker(work)

    def set_rollout_fn(self, rollout_fn: RolloutFn) -> None:
        """Enable rollouts later (serve loads the policy after the first frame is out)."""
        self.rollout_fn = rollout_fn
        self._announce("")

    def load_offered(self, name: str) -> None:
        """Show the record the menu offers as `name`; a name it does not offer is refused, not resolved."""
        path = self.records.get(name)
        try:
            if path is None:
                raise BadInputError(f"record {name!r}: not one of the offered records")
            self.set_record(load_record(path))
            self._announce(f"Loaded `{name}`.")
        except GaudpError as e:
            self._announce(f"Could not load `{name}`: {e}")

    def _announce(self, message: str, busy: bool = False) -> None:
        for panel in self.panels:
            panel.loading(message, busy)

    # ---------------------------------------------------------------------------------------- render
    def _render_loop(self) -> None:
        while True:
            with self._cv:
                while self._rendered >= self._requested and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                target, state, record = self._requested, self.state, self.record
                t0 = time.perf_counter()
                try:
                    if record is not None:
                        self._render(record, state)
                except Exception as e:  # keep serving; tests see it through wait_idle
                    self._render_error = e
                self.last_render_s = time.perf_counter() - t0
                self._rendered = target
                self._cv.notify_all()

    def _render(self, record: EpisodeRecord, state: ViewState) -> None:
        t = int(np.clip(state.step, 0, record.num_steps - 1))
        ci = views.latest_chunk_index(record, t)
        if ci >= 0 and not kinematics.PandaFK.ready():
            self._warm_fk()  # predicted chunks need kinematics: load it after this frame is out, then redraw
        frame = Frame(
            record,
            t,
            state,
            self.config,
            int(self._field_index[t]),
            self._paths.executed,
            self._paths.chunk(ci),
        )
        with self.server.atomic():
            for panel in self.panels:
                panel.draw(frame)

    def _warm_fk(self) -> None:
        if self._fk_thread is not None:
            return

        def load() -> None:
            time.sleep(self.config.fk_delay_s)  # let the first frame reach the browser first
            try:
                kinematics.PandaFK.warm_up()
            except Exception as e:  # noqa: BLE001 - no overlay is better than no app
                self._render_error = e
                return
            with self._cv:
                if self._paths is not None and self._paths.wants_fk:
                    self._paths = kinematics.RecordPaths(self._paths.record)
                self._requested += 1
                self._cv.notify_all()

        self._fk_thread = threading.Thread(target=load, name="workbench-fk", daemon=True)
        self._fk_thread.start()


def start_server(
    record: EpisodeRecord | None = None,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    rollout_fn: RolloutFn | None = None,
    config: AppConfig | None = None,
    records: dict[str, Path] | None = None,
    look_at: tuple[float, float, float] | None = None,
    results: ResultsSource | None = None,
):
    """Start viser on host:port (viser moves to the next free port if busy: read server.get_port())."""
    server = make_server(host, port)
    return server, attach(
        server,
        record,
        rollout_fn=rollout_fn,
        config=config,
        records=records,
        look_at=look_at,
        results=results,
    )


def attach(
    server,
    record: EpisodeRecord | None = None,
    *,
    rollout_fn: RolloutFn | None = None,
    config: AppConfig | None = None,
    records: dict[str, Path] | None = None,
    look_at: tuple[float, float, float] | None = None,
    results: ResultsSource | None = None,
) -> Workbench:
    """Build the workbench on a running server (see make_server). `results`: the evaluations the Results and
    Compare tabs browse and replay (None: those tabs say how to get some)."""
    if record is not None:
        _aim_initial_camera(server, record, look_at)
    return Workbench(server, record, rollout_fn=rollout_fn, config=config, records=records, results=results)


def _aim_initial_camera(server, record: EpisodeRecord, look_at=None) -> None:
    """New browsers start on the workspace with its Gaussians in sight, left of the control panel and with no
    camera's frustum between the view and the field (workbench.app.framing)."""
    from workbench.app.framing import opening_view

    view = opening_view(record, look_at)
    if view is None:
        return
    eye, target = view
    server.initial_camera.position = tuple(float(x) for x in eye)
    server.initial_camera.look_at = tuple(float(x) for x in target)
    server.initial_camera.up = (0.0, 0.0, 1.0)
