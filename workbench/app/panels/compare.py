"""Compare tab: two policies of one task on the same seed, A/B on one timeline.

A and B are any two policies of the shown record's task that `Host.results` offers (every evaluated cell,
each under its own protocol, and the shipped checkpoints). Both replays come from the replay cache or run
once; A becomes the page's record (the 3-D view shows its Gaussians; "swap" shows B's) and this panel keeps
B, drawn at the same step: both predicted chunks in the 3-D scene and in every camera image, A cyan and B
magenta, with a legend.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from gaudp.types import EpisodeRecord
from workbench.app import compare_views as cv
from workbench.app import kinematics, views
from workbench.app.panels.base import Frame, Host, Panel

INTRO = (
    "Pick two policies of this task and a seed: both episodes replay (or load from the cache) and play on "
    "one timeline, A's predicted chunks in cyan and B's in magenta, in the 3-D view and in every camera."
)
NO_RESULTS = "_Start `serve` with `--results DIR` to compare policies._"


class ComparePanel(Panel):
    label = "Compare"

    def build(self, app: Host, tab: Any) -> None:
        self._app, self._gui, self._tab, self._scene = app, app.server.gui, tab, app.server.scene
        self._choices: dict[str, Any] = {}
        self._task: str | None = None
        self._pair: tuple[EpisodeRecord, EpisodeRecord] | None = None  # (A, B), padded to one length
        # a finished comparison (its pair and labels) waiting for bind, under the server's render lock, to become
        # _pair and _labels, so a frame never draws a new pair with the old pair's paths or labels
        self._pending: tuple[tuple[EpisodeRecord, EpisodeRecord], tuple[str, str]] | None = None
        self._labels: tuple[str, str] = cv.NAMES
        self._paths: dict[int, kinematics.RecordPaths] = {}
        self.other: EpisodeRecord | None = None  # the one of A, B that is not the page's record
        # set once A and B hold the task's policies and their default pair (or the listing failed): a
        # dropdown's options change before its value does, so their options alone do not say it is done
        self.choices_ready = threading.Event()
        self.compare_images: dict[str, Any] = {}
        with tab:
            self.compare_md = self._gui.add_markdown(INTRO if app.results is not None else NO_RESULTS)
            self.a_dropdown = self._gui.add_dropdown("A", ("-",), disabled=True)
            self.b_dropdown = self._gui.add_dropdown("B", ("-",), disabled=True)
            self.compare_seed = self._gui.add_number(
                "seed ", initial_value=1000, min=0, max=2**31 - 1, step=1
            )
            self.compare_button = self._gui.add_button("compare A / B on this seed", disabled=True)
            self.compare_button.on_click(
                lambda _e: self.start(
                    self.a_dropdown.value, self.b_dropdown.value, int(self.compare_seed.value)
                )
            )
            self.swap_button = self._gui.add_button(
                "3-D view: show the other policy's Gaussians", disabled=True
            )
            self.swap_button.on_click(lambda _e: self.swap())
            self.legend_md = self._gui.add_markdown("")
        empty = (np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8))
        self.compare_chunks = self._scene.add_line_segments(
            "/compare/chunks", *empty, thickness=5.0, thickness_units="screen", visible=False
        )
        self.compare_executed = self._scene.add_line_segments(
            "/compare/executed", *empty, thickness=2.0, thickness_units="screen", visible=False
        )

    # ------------------------------------------------------------------------------------ choices
    def _offer(self, task: str) -> None:
        """Fill A and B with the task's policies (in the background: resolving checkpoints reads files)."""

        self.choices_ready.clear()

        def load() -> None:
            try:
                choices = self._app.results.policies(task)
            except Exception as e:  # noqa: BLE001 - shown in the page
                self.compare_md.content = f"Could not list the policies of {task}: `{type(e).__name__}: {e}`"
                self.choices_ready.set()
                return
            if task != self._task:
                return
            self._choices = {c.label: c for c in choices}
            names = tuple(self._choices) or ("-",)
            for dropdown in (self.a_dropdown, self.b_dropdown):
                dropdown.options = names
                dropdown.disabled = not self._choices
            self._default_pair(self._app.record)
            self.compare_button.disabled = len(self._choices) < 2
            self.compare_md.content = (
                INTRO if len(self._choices) >= 2 else f"_Fewer than two policies of {task} here._"
            )
            self.choices_ready.set()

        threading.Thread(target=load, name="workbench-compare-choices", daemon=True).start()

    def _default_pair(self, record: EpisodeRecord | None) -> None:
        """A: the policy of the record on show when it is a replay of one on offer (else the first); B: the next
        policy with another checkpoint."""
        if not self._choices:
            return
        names = list(self._choices)
        replay = (record.meta.get("replay") or {}) if record is not None else {}
        shown = [
            n for n in names if (c := self._choices[n]).cell is not None and c.cell.name == replay.get("cell")
        ]
        shown += [n for n in names if str(self._choices[n].ckpt) == replay.get("ckpt")]
        a = (shown or names)[0]
        b = self.b_dropdown.value
        if b not in self._choices or self._choices[b].ckpt == self._choices[a].ckpt:
            b = next((n for n in names if self._choices[n].ckpt != self._choices[a].ckpt), names[-1])
        self.a_dropdown.value, self.b_dropdown.value = a, b

    def choice(self, label: str):
        """The PolicyChoice offered under `label` (None for a label the lists do not hold)."""
        return self._choices.get(label)

    def start(self, a: str, b: str, seed: int) -> threading.Thread | None:
        """Replay A and B on `seed` in the background worker, then show them on one timeline."""
        if a not in self._choices or b not in self._choices:
            self.legend_md.content = f"_Pick A and B from the lists (got {a!r}, {b!r})._"
            return None

        def work() -> None:
            self.legend_md.content = (
                f"_Replaying seed {seed}: A then B (a cached episode loads in seconds, a new "
                "500-step one takes one to three minutes on this CPU) ..._"
            )
            try:
                ra, rb = self._app.results.compare(self._choices[a], self._choices[b], seed)
            except Exception as e:  # noqa: BLE001 - shown in the page
                self.legend_md.content = f"Could not compare: `{type(e).__name__}: {e}`"
                return
            n = max(ra.record.num_steps, rb.record.num_steps)
            pair = (cv.pad_record(ra.record, n), cv.pad_record(rb.record, n))
            self._pending = (pair, (a, b))
            self._app.set_record(pair[0])
            self.legend_md.content = cv.legend_markdown((a, b), pair)

        thread = self._app.run_in_worker(work)
        if thread is None:
            self.legend_md.content = "_Another replay or rollout is running; try again when it is done._"
        return thread

    def swap(self) -> None:
        """Show the other policy's record on the page (its Gaussians in 3-D), at the same step."""
        if self._pair is None or self._app.record is None:
            return
        step, other = self._app.state.step, self.other
        if other is not None:
            self._app.set_record(other)
            self._app.goto(step)

    # ------------------------------------------------------------------------------------ the page
    def bind(self, record: EpisodeRecord) -> None:
        for h in self.compare_images.values():
            h.remove()
        self.compare_images = {}
        if self._pending is not None and record is self._pending[0][0]:
            (self._pair, self._labels), self._pending = self._pending, None
        if self._pair is not None and any(record is r for r in self._pair):
            self.other = self._pair[1] if record is self._pair[0] else self._pair[0]
            self._paths = {i: kinematics.RecordPaths(r) for i, r in enumerate(self._pair)}
            blank = np.zeros((8, 16, 3), np.uint8)
            with self._tab:
                self.compare_images = {
                    name: self._gui.add_image(blank, label=name, format="jpeg") for name in record.cameras
                }
        else:
            self._pair, self.other, self._paths = None, None, {}
            self.legend_md.content = ""
            self.compare_seed.value = int(record.seed)
        self.swap_button.disabled = self._pair is None
        if self._app.results is not None and record.task != self._task:
            self._task = record.task
            self._offer(record.task)
        elif self._pair is None:
            self._default_pair(record)

    def _chunk(self, i: int, t: int) -> np.ndarray | None:
        rec, paths = self._pair[i], self._paths[i]
        if paths.wants_fk and kinematics.PandaFK.ready():  # kinematics came in after binding
            paths = self._paths[i] = kinematics.RecordPaths(rec)
        return paths.chunk(views.latest_chunk_index(rec, cv.step_at(rec, t)))

    def draw(self, frame: Frame) -> None:
        if self._pair is None:
            self.compare_chunks.visible = self.compare_executed.visible = False
            return
        t = frame.t
        chunks = (self._chunk(0, t), self._chunk(1, t))
        segs, cols = [], []
        for i, chunk in enumerate(chunks):
            for p in chunk if chunk is not None else []:
                s = views.segments(p)
                segs.append(s)
                cols.append(np.broadcast_to(cv.COMPARE_COLORS[i], (len(s), 2, 3)))
        self._set(self.compare_chunks, segs, cols)
        other = 1 if frame.record is self._pair[0] else 0
        ex = self._paths[other].executed[: cv.step_at(self._pair[other], t) + 1]
        dim = cv.COMPARE_COLORS[other] // 2 + 60
        segs = [views.segments(ex[:, a]) for a in range(ex.shape[1])]
        self._set(self.compare_executed, segs, [np.broadcast_to(dim, (len(s), 2, 3)) for s in segs])
        for name, cam in frame.record.cameras.items():
            imgs = tuple(r.steps[cv.step_at(r, t)].rgb.get(name) for r in self._pair)
            if name in self.compare_images and all(img is not None for img in imgs):
                self.compare_images[name].image = cv.ab_image(
                    cam, imgs, chunks, frame.config.image_width * 2, self._labels
                )

    @staticmethod
    def _set(handle, segs: list[np.ndarray], cols: list[np.ndarray]) -> None:
        keep = [i for i, s in enumerate(segs) if len(s)]
        if not keep:
            handle.visible = False
            return
        handle.points = np.concatenate([segs[i] for i in keep]).astype(np.float32)
        handle.colors = np.concatenate([cols[i] for i in keep]).astype(np.uint8)
        handle.visible = True
