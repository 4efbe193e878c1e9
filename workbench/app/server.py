"""The workbench server: one viser scene + GUI that replays an EpisodeRecord on a shared timeline.

Handles are created once and updated in place. GUI callbacks only change `ViewState` and wake a single
render thread, which draws the newest requested state (scrubbing coalesces instead of queueing, and
concurrent callbacks from viser's thread pool cannot interleave half-drawn steps).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gaudp.config import register_presets
from gaudp.errors import BadInputError, GaudpError
from gaudp.types import EpisodeRecord
from workbench.app import kinematics, views
from workbench.app.boot import make_server
from workbench.app.record_io import load_record

RolloutFn = Callable[[int], EpisodeRecord]


@dataclass
class AppConfig:
    """Display budget. max_gaussians caps what is sent per step (32 B each over the websocket)."""

    image_width: int = 256
    max_gaussians: int | None = 200_000
    play_fps: float = 10.0
    frustum_scale: float = 0.12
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


register_presets(AppConfig, {
    "tiny": AppConfig(image_width=128, max_gaussians=20_000),
    "cpu": AppConfig(),
    "paper": AppConfig(image_width=320, max_gaussians=1_000_000),
})


@dataclass(frozen=True)
class ViewState:
    """Everything the picture depends on; GUI callbacks replace it, the render thread reads it."""

    step: int = 0
    model: str = views.DEFAULT_MODEL
    opacity_min: float = 0.05
    color_by: str = "rgb"
    crop_workspace: bool = True
    channel: str = "colour"
    show_frustums: bool = True
    show_chunks: bool = True


def _wxyz(R: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(R, dtype=np.float64)).wxyz


class Workbench:
    """The app. `record` may be None (empty page until a rollout or a menu load delivers one).

    rollout_fn(seed) -> EpisodeRecord is injected by the CLI (the app never imports the simulator);
    `records` maps menu names to files the user allowed (a name is all the browser can send).
    """

    def __init__(self, server, record: EpisodeRecord | None = None, *, rollout_fn: RolloutFn | None = None,
                 config: AppConfig | None = None, records: dict[str, Path] | None = None) -> None:
        self.server = server
        self.config = config or AppConfig()
        self.rollout_fn = rollout_fn
        self.records = dict(records or {})
        self.record: EpisodeRecord | None = None
        self.state = ViewState(crop_workspace=self.config.crop_workspace)
        self._cv = threading.Condition()
        self._requested = 0
        self._rendered = 0
        self._render_error: BaseException | None = None
        self._closed = False
        self._splat_cache: OrderedDict = OrderedDict()
        self._splat_key = None
        self._per_record: list = []
        self.splats = None
        self.frustums: dict[str, object] = {}
        self.camera_images: dict[str, object] = {}
        self.grid_images: dict[int, object] = {}
        self.recon_images: list = []
        self.last_render_s = 0.0
        self._playing = threading.Event()
        self._rollout_thread: threading.Thread | None = None
        self._fk_thread: threading.Thread | None = None  # loads the Panda kinematics after the first frame
        self._build_gui()
        self._render_thread = threading.Thread(target=self._render_loop, name="workbench-render", daemon=True)
        self._render_thread.start()
        threading.Thread(target=self._play_loop, name="workbench-play", daemon=True).start()
        if record is not None:
            self.set_record(record)

    # ------------------------------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui, scene = self.server.gui, self.server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, plane="xy", position=(0, 0, -0.001))
        gui.configure_theme(control_width="large")
        self.title = gui.add_markdown("**GauDP workbench**: no record loaded")
        with gui.add_folder("Timeline"):
            self.step_slider = gui.add_slider("step", min=0, max=1, step=1, initial_value=0)
            self.prev_button = gui.add_button("◀ prev")
            self.next_button = gui.add_button("next ▶")
            self.play_checkbox = gui.add_checkbox("play", initial_value=False)
            self.fps_slider = gui.add_slider("fps", min=1, max=30, step=1, initial_value=int(self.config.play_fps))
            self.fail_button = gui.add_button("jump to failure", color="red")
            self.success_button = gui.add_button("jump to success", color="green")
        tabs = gui.add_tab_group()
        self.tab_rollout = tabs.add_tab("Rollout")
        self.tab_gaussians = tabs.add_tab("Gaussians")
        self.tab_dispatch = tabs.add_tab("Dispatch")
        self.tab_cameras = tabs.add_tab("Cameras")
        self.tab_recon = tabs.add_tab("Recon")
        with self.tab_rollout:
            self.status_md = gui.add_markdown("")
            self.seed_number = gui.add_number("seed", initial_value=1000, min=0, max=2**31 - 1, step=1)
            self.rollout_button = gui.add_button("run new rollout", disabled=self.rollout_fn is None)
            self.rollout_md = gui.add_markdown("" if self.rollout_fn else "_Start `serve` with --ckpt and --task "
                                               "to run rollouts from here._")
            if self.records:
                self.record_dropdown = gui.add_dropdown("record", tuple(self.records), initial_value=next(iter(self.records)))
                self.load_button = gui.add_button("load record")
                self.load_button.on_click(lambda _e: self._start_worker(self._load_selected))
        with self.tab_gaussians:
            self.model_dropdown = gui.add_dropdown("model", (views.DEFAULT_MODEL,), initial_value=views.DEFAULT_MODEL)
            self.opacity_slider = gui.add_slider("opacity ≥", min=0.0, max=1.0, step=0.01,
                                                 initial_value=self.state.opacity_min)
            self.color_dropdown = gui.add_dropdown("colour by", ("rgb", "view"), initial_value="rgb")
            self.crop_checkbox = gui.add_checkbox("crop to workspace", initial_value=self.state.crop_workspace,
                                                  hint="hide Gaussians outside the table's workspace box "
                                                       "(floor and background pixels land metres away)")
            self.frustum_checkbox = gui.add_checkbox("camera frustums", initial_value=True)
            self.chunk_checkbox = gui.add_checkbox("action chunks", initial_value=True)
            self.gaussian_md = gui.add_markdown("")
        with self.tab_dispatch:
            self.channel_dropdown = gui.add_dropdown("channel", views.GRID_CHANNELS, initial_value="colour")
            self.dispatch_md = gui.add_markdown("")
        with self.tab_recon:
            self.recon_md = gui.add_markdown("")

        def bind(handle, field, cast=lambda v: v):
            handle.on_update(lambda _e: self._set(**{field: cast(handle.value)}))

        bind(self.step_slider, "step", int)
        bind(self.model_dropdown, "model", str)
        bind(self.opacity_slider, "opacity_min", float)
        bind(self.color_dropdown, "color_by", str)
        bind(self.crop_checkbox, "crop_workspace", bool)
        bind(self.channel_dropdown, "channel", str)
        bind(self.frustum_checkbox, "show_frustums", bool)
        bind(self.chunk_checkbox, "show_chunks", bool)
        self.prev_button.on_click(lambda _e: self.goto(self.state.step - 1))
        self.next_button.on_click(lambda _e: self.goto(self.state.step + 1))
        self.fail_button.on_click(lambda _e: self.jump_to_failure())
        self.success_button.on_click(lambda _e: self.jump_to_success())
        self.play_checkbox.on_update(lambda _e: self._playing.set() if self.play_checkbox.value else self._playing.clear())
        self.rollout_button.on_click(lambda _e: self.start_rollout(int(self.seed_number.value)))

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

    def _set(self, **changes) -> None:
        with self._cv:
            self.state = replace(self.state, **changes)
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

    def set_rollout_fn(self, rollout_fn: RolloutFn) -> None:
        """Enable the rollout button later (serve loads the policy after the first frame is out)."""
        self.rollout_fn = rollout_fn
        self.rollout_button.disabled = False
        self.rollout_md.content = ""

    # -------------------------------------------------------------------------------------- records
    def set_record(self, record: EpisodeRecord) -> None:
        """Swap in a record: rebuild per-record handles (cameras, grids), reset the timeline."""
        if record.num_steps == 0:
            raise BadInputError("record: it has no steps to show")
        with self._cv:  # hold off the renderer while handles change
            self.record = record
            self._gstep = views.gaussian_steps(record)
            fk_ready = kinematics.PandaFK.ready()
            self._exec = kinematics.executed_ee_path(record, use_fk=fk_ready)
            if not fk_ready and kinematics.needs_fk(record):
                self._warm_fk()  # the path fills in after the first frame
            self._chunks: dict[int, np.ndarray] = {}
            self._splat_cache.clear()
            self._splat_key = None
            self._rebuild_record_handles(record)
            models = views.all_model_names(record) or [views.DEFAULT_MODEL]
            self.model_dropdown.options = tuple(models)
            model = self.state.model if self.state.model in models else models[-1]
            self.model_dropdown.value = model
            self.step_slider.max = max(1, record.num_steps - 1)
            self.fail_button.disabled = views.failure_step(record) is None
            self.success_button.disabled = record.first_success_step() is None
            self.title.content = (f"**GauDP workbench**: {record.task}, seed {record.seed}, {record.source}, "
                                  f"{record.num_steps} steps, {'success' if record.success else 'failure'}")
            self.recon_md.content = views.recon_markdown(record)
            self.state = replace(self.state, step=0, model=model)
            self._requested += 1
            self._cv.notify_all()
        self.step_slider.value = 0

    def _rebuild_record_handles(self, record: EpisodeRecord) -> None:
        gui, scene = self.server.gui, self.server.scene
        for h in self._per_record:
            h.remove()
        self._per_record = []
        self.frustums, self.camera_images, self.grid_images, self.recon_images = {}, {}, {}, []
        if self.splats is not None:
            self.splats.remove()
            self.splats = None
        blank = np.zeros((8, 8, 3), np.uint8)
        for name, cam in record.cameras.items():
            K = np.asarray(cam.K)
            T = np.asarray(cam.world_from_cam)
            fr = scene.add_camera_frustum(
                f"/cams/{name}", fov=float(2 * np.arctan(cam.height / (2 * K[1, 1]))), aspect=cam.width / cam.height,
                scale=self.config.frustum_scale, wxyz=_wxyz(T[:3, :3]), position=T[:3, 3], image=blank,
                format="jpeg", color=(90, 90, 90), thickness=2.0, thickness_units="screen")
            self.frustums[name] = fr
            self._per_record.append(fr)
        with self.tab_cameras:
            for name in record.cameras:
                h = gui.add_image(blank, label=name, format="jpeg")
                self.camera_images[name] = h
                self._per_record.append(h)
        with self.tab_dispatch:
            for a, agent in enumerate(record.agent_names):
                h = gui.add_image(blank, label=f"{agent} (agent {a})", format="png")
                self.grid_images[a] = h
                self._per_record.append(h)
        with self.tab_recon:
            recon = record.meta.get("recon") or {}
            groups = [("input", recon.get("inputs") or {}), ("GT", recon.get("gt") or {})]
            groups += [(f"render {m}", imgs) for m, imgs in (recon.get("renders") or {}).items()]
            for label, imgs in groups:
                for cam, img in imgs.items():
                    h = gui.add_image(views.upscale(np.asarray(img), self.config.image_width), label=f"{label}: {cam}")
                    self.recon_images.append(h)
                    self._per_record.append(h)
        self.chunk_lines = scene.add_line_segments("/chunks", np.zeros((1, 2, 3), np.float32),
                                                   np.zeros((1, 2, 3), np.uint8), thickness=4.0,
                                                   thickness_units="screen", visible=False)
        self.exec_lines = scene.add_line_segments("/executed", np.zeros((1, 2, 3), np.float32),
                                                  np.zeros((1, 2, 3), np.uint8), thickness=2.0,
                                                  thickness_units="screen", visible=False)
        A = len(record.agent_names)
        self.ee_points = scene.add_point_cloud("/ee", np.zeros((A, 3), np.float32),
                                               np.stack([views.agent_color(a) for a in range(A)]),
                                               point_size=0.02, point_shape="circle", precision="float32",
                                               visible=False)
        self._per_record += [self.chunk_lines, self.exec_lines, self.ee_points]

    # ------------------------------------------------------------------------------------- rollouts
    def _start_worker(self, fn: Callable[[], None]) -> bool:
        if self._rollout_thread is not None and self._rollout_thread.is_alive():
            return False
        self._rollout_thread = threading.Thread(target=fn, name="workbench-worker", daemon=True)
        self._rollout_thread.start()
        return True

    def start_rollout(self, seed: int) -> threading.Thread | None:
        """Run rollout_fn(seed) in a worker thread; the page stays live and shows the result when done."""
        if self.rollout_fn is None:
            self.rollout_md.content = "_No rollout source configured._"
            return None

        def work() -> None:
            self.rollout_button.disabled = True
            self.rollout_md.content = f"Running rollout, seed {seed} ..."
            t0 = time.perf_counter()
            try:
                record = self.rollout_fn(seed)
                self.set_record(record)
                self.rollout_md.content = (f"Rollout seed {seed}: {'success' if record.success else 'failure'}, "
                                           f"{record.num_steps} steps, {time.perf_counter() - t0:.1f} s")
            except Exception as e:  # shown in the page; the server keeps running
                self.rollout_md.content = f"Rollout seed {seed} failed: `{type(e).__name__}: {e}`"
            finally:
                self.rollout_button.disabled = False

        return self._rollout_thread if self._start_worker(work) else None

    def _load_selected(self) -> None:
        name = self.record_dropdown.value
        path = self.records.get(name)
        try:
            if path is None:
                raise BadInputError(f"record {name!r}: not one of the offered records")
            self.set_record(load_record(path))
            self.rollout_md.content = f"Loaded `{name}`."
        except GaudpError as e:
            self.rollout_md.content = f"Could not load `{name}`: {e}"

    def _play_loop(self) -> None:
        while not self._closed:
            if not self._playing.wait(0.2) or self.record is None:
                continue
            self.goto((self.state.step + 1) % self.record.num_steps)
            time.sleep(1.0 / max(1, self.fps_slider.value))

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

    def _chunk(self, i: int) -> np.ndarray | None:
        if i < 0:
            return None
        if i not in self._chunks:
            if not kinematics.PandaFK.ready():
                # predicted chunks need forward kinematics; load it after this frame is out, then redraw
                self._warm_fk()
                return None
            self._chunks[i] = kinematics.chunk_ee_path(self.record, i)
        return self._chunks[i]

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
                if self.record is not None and kinematics.needs_fk(self.record):
                    self._exec = kinematics.executed_ee_path(self.record)
                self._requested += 1
                self._cv.notify_all()

        self._fk_thread = threading.Thread(target=load, name="workbench-fk", daemon=True)
        self._fk_thread.start()

    def _splat_arrays(self, record: EpisodeRecord, gi: int, state: ViewState):
        key = (gi, state.model, round(state.opacity_min, 4), state.color_by, state.crop_workspace)
        if key in self._splat_cache:
            self._splat_cache.move_to_end(key)
            return key, self._splat_cache[key]
        s = record.steps[gi]
        models = views.models_at(s)
        g = models.get(state.model) or next(iter(models.values()))
        arrays = views.splat_arrays(g, s.gaussians_frame_world_from, state.opacity_min, state.color_by,
                                    views.view_ids(g, s.info), self.config.max_gaussians,
                                    views.WORKSPACE_BOUNDS if state.crop_workspace else None)
        if self.config.cache_fields:
            self._splat_cache[key] = arrays
            while len(self._splat_cache) > self.config.cache_fields:
                self._splat_cache.popitem(last=False)
        return key, arrays

    def _render(self, record: EpisodeRecord, state: ViewState) -> None:
        t = int(np.clip(state.step, 0, record.num_steps - 1))
        s = record.steps[t]
        width = self.config.image_width
        ci = views.latest_chunk_index(record, t)
        chunk = self._chunk(ci)
        A = len(record.agent_names)
        colors = [views.agent_color(a) for a in range(A)]
        with self.server.atomic():
            # Gaussians: one node, replaced in place only when the field or the display options change
            gi = int(self._gstep[t])
            if gi >= 0:
                key, (c, cov, rgb, op) = self._splat_arrays(record, gi, state)
                if key != self._splat_key:
                    if len(c) == 0:  # e.g. the crop leaves nothing: show nothing
                        if self.splats is not None:
                            self.splats.visible = False
                    elif self.splats is None:
                        self.splats = self.server.scene.add_gaussian_splats("/gaussians", c, cov, rgb, op)
                    else:
                        self.splats.set_gaussians(c, cov, rgb, op)
                        self.splats.visible = True
                    self._splat_key = key
                crop = ", cropped to the workspace" if state.crop_workspace else ""
                self.gaussian_md.content = (f"{len(c):,} Gaussians shown (field from step {record.steps[gi].step}, "
                                            f"model `{state.model}`{crop})")
            elif self.splats is not None:
                self.splats.visible = False
                self._splat_key = None
                self.gaussian_md.content = "_No Gaussians up to this step._"
            # trajectories: executed path so far, the current chunk, the current EE positions
            ee = self._exec[t]
            if np.isfinite(ee).all():
                self.ee_points.points = ee.astype(np.float32)
                self.ee_points.visible = True
            exec_seg = [views.segments(self._exec[: t + 1, a]) for a in range(A)]
            self._set_lines(self.exec_lines, exec_seg, [c // 2 + 60 for c in colors], True)
            chunk_seg = [views.segments(p) for p in chunk] if chunk is not None else []
            self._set_lines(self.chunk_lines, chunk_seg, colors, state.show_chunks)
            # camera images with the projected chunk (bright) and executed path (dim)
            for name, cam in record.cameras.items():
                img = s.rgb.get(name)
                if img is None:
                    continue
                paths, cols = [], []
                for a in range(A):
                    paths.append(views.project_path(cam, self._exec[: t + 1, a]))
                    cols.append(colors[a] // 2 + 60)
                if chunk is not None and state.show_chunks:
                    paths += [views.project_path(cam, p) for p in chunk]
                    cols += colors
                over = views.draw_paths(img, paths, cols, thickness=max(1, img.shape[1] // 160))
                self.frustums[name].image = over
                self.frustums[name].visible = state.show_frustums
                self.camera_images[name].image = views.upscale(over, width)
            # dispatched grids, one image per agent for the chosen channel
            grids = views.dispatched_grids(record.steps[gi] if gi >= 0 else s, A, state.model)
            for a, h in self.grid_images.items():
                if a in grids and state.channel in grids[a]:
                    h.image = views.upscale(views.grid_channel_image(grids[a][state.channel], state.channel), width)
            self.dispatch_md.content = ("" if grids else "_No dispatched grids at this step._")
            self.status_md.content = views.status_markdown(record, t)

    @staticmethod
    def _set_lines(handle, per_agent: list[np.ndarray], colors: list[np.ndarray], visible: bool) -> None:
        pts = [p for p in per_agent if len(p)]
        if not pts or not visible:
            handle.visible = False
            return
        cols = [np.broadcast_to(c, (len(p), 2, 3)) for p, c in zip(per_agent, colors, strict=True) if len(p)]
        handle.points = np.concatenate(pts).astype(np.float32)
        handle.colors = np.concatenate(cols).astype(np.uint8)
        handle.visible = True


def start_server(record: EpisodeRecord | None = None, *, host: str = "127.0.0.1", port: int = 8080,
                 rollout_fn: RolloutFn | None = None, config: AppConfig | None = None,
                 records: dict[str, Path] | None = None, look_at: tuple[float, float, float] | None = None):
    """Start viser on host:port (viser moves to the next free port if busy: read server.get_port())."""
    server = make_server(host, port)
    return server, attach(server, record, rollout_fn=rollout_fn, config=config, records=records, look_at=look_at)


def attach(server, record: EpisodeRecord | None = None, *, rollout_fn: RolloutFn | None = None,
           config: AppConfig | None = None, records: dict[str, Path] | None = None,
           look_at: tuple[float, float, float] | None = None) -> Workbench:
    """Build the workbench on a running server (see make_server)."""
    if record is not None:
        _aim_initial_camera(server, record, look_at)
    return Workbench(server, record, rollout_fn=rollout_fn, config=config, records=records)


def _aim_initial_camera(server, record: EpisodeRecord, look_at=None) -> None:
    """New browsers start on the workspace with the Gaussians in sight: from the global (or first) camera's side
    of the table, turned 35 degrees about the vertical and pulled back and up, so that no camera's frustum image
    sits between the view and the field."""
    cams = record.cameras
    name = next((n for n in cams if "global" in n), next(iter(cams), None))
    if name is None:
        return
    target = np.asarray(look_at if look_at is not None else (0.0, 0.0, 0.1), dtype=np.float64)
    d = np.asarray(cams[name].world_from_cam, np.float64)[:3, 3] - target
    a = np.radians(35.0)
    d[:2] = [d[0] * np.cos(a) - d[1] * np.sin(a), d[0] * np.sin(a) + d[1] * np.cos(a)]
    horizontal = max(float(np.linalg.norm(d[:2])), 1e-6)
    d[:2] *= 1.5 / horizontal
    d[2] = 1.0
    server.initial_camera.position = tuple(float(x) for x in target + d)
    server.initial_camera.look_at = tuple(float(x) for x in target)
    server.initial_camera.up = (0.0, 0.0, 1.0)
