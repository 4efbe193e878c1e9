"""The results the page may browse and the replays it may ask for, bound by `serve` and handed to the app.

The app never drives the simulator itself: the Results and Compare panels reach evaluated cells, their
checkpoints and replays only through this object (`Host.results`), which the CLI builds from the folder the
user named. Replays are filed in a `gaudp.evaluate.replay.ReplayCache` as episode records (record_io's
.npz); a policy without a reconstructor of its own gets the simulator's depth back-projected into a field
at each policy call, so its 3-D view is not empty (named `depth`, never mistaken for a GauDP field).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

from gaudp.errors import BadInputError
from gaudp.io import relative_to_root
from gaudp.types import EpisodeRecord

DEPTH_STRIDE = 2  # every 2nd pixel of each agent camera: ~3k Gaussians a view at the fast profile


@dataclass(frozen=True)
class PolicyChoice:
    """One policy a comparison may pick: an evaluated cell (under its own protocol) or a shipped checkpoint
    (under the protocol of the policy it is compared with: protocol None)."""

    label: str
    task: str
    ckpt: Path
    protocol: object | None  # gaudp.evaluate.replay.Protocol
    note: str
    cell: object | None = None  # gaudp.evaluate.cells.Cell


def add_depth_field(record: EpisodeRecord, stride: int = DEPTH_STRIDE) -> None:
    """At each policy call, the agent cameras' rendered depth as a pixel-aligned field in view 0's frame; the
    depth images of the other steps are dropped (they would double the record's size)."""
    import numpy as np

    from workbench.app.depth_gaussians import gaussians_from_depth, stack_views

    names = [c for c in record.meta.get("agent_cameras", []) if c in record.cameras]
    if not names:
        return
    cam0 = record.cameras[names[0]]
    for s in record.steps:
        if s.predicted_chunk is None or s.gaussians is not None or any(c not in s.depth for c in names):
            s.depth = {}
            continue
        s.gaussians = stack_views(
            [
                gaussians_from_depth(
                    s.rgb[c],
                    s.depth[c],
                    record.cameras[c],
                    stride=stride,
                    frame="cam0",
                    world_from_frame=cam0.world_from_cam,
                )
                for c in names
            ]
        )
        s.gaussians_frame_world_from = np.asarray(cam0.world_from_cam)
        s.info["gaussians_model"] = "depth"


class ResultsSource:
    """Cells under `results_dir`, their checkpoints (gaudp.evaluate.resolve) and cached replays."""

    def __init__(
        self,
        results_dir: str | os.PathLike | None,
        cache_dir: str | os.PathLike | None = None,
        root: str | os.PathLike | None = None,
    ) -> None:
        self.results_dir = Path(results_dir).resolve() if results_dir is not None else None
        self._cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._root = Path(root).resolve() if root is not None else None
        self._lock = threading.Lock()
        self._cells: list | None = None
        self._ckpts: dict[str, object] = {}
        self._cache = None

    @property
    def cache_dir(self) -> Path:
        """Where replays are filed (default: gaudp.evaluate.replay.default_cache_dir(), resolved on first use:
        gaudp.evaluate loads torch and the simulator, which `serve` must not wait for before its first frame)."""
        if self._cache_dir is None:
            from gaudp.evaluate.replay import default_cache_dir

            self._cache_dir = default_cache_dir()
        return self._cache_dir

    @property
    def root(self) -> Path:
        """The repository the results belong to (plans/ and checkpoints/ are read from there)."""
        if self._root is None:
            from gaudp.evaluate.resolve import repository_of

            self._root = repository_of(self.results_dir or Path.cwd())
        return self._root

    def shown(self, p: Path) -> str:
        return relative_to_root(p, self.root)

    # ---------------------------------------------------------------------------------------- cells
    def cells(self) -> list:
        """Every evaluated cell (read once; `reload` reads the folder again)."""
        with self._lock:
            if self._cells is None:
                from gaudp.evaluate.cells import find_cells

                self._cells = [] if self.results_dir is None else find_cells(self.results_dir)
            return self._cells

    def reload(self) -> list:
        with self._lock:
            self._cells = None
            self._ckpts.clear()
        return self.cells()

    def cell(self, name: str):
        """The cell the page names; any other name is refused (the browser can only send names it was offered)."""
        found = next((c for c in self.cells() if c.name == name), None)
        if found is None:
            raise BadInputError(f"cell {name!r}: not one of the results under {self.results_dir}")
        return found

    def checkpoint(self, cell):
        """The cell's ResolvedCheckpoint (gaudp.evaluate.resolve's rule), found once."""
        with self._lock:
            if cell.name not in self._ckpts:
                from gaudp.evaluate.resolve import resolve_cell_checkpoint

                self._ckpts[cell.name] = resolve_cell_checkpoint(cell.result, cell.folder, self.root)
            return self._ckpts[cell.name]

    # -------------------------------------------------------------------------------------- replays
    def _replays(self):
        with self._lock:  # one cache (and one loaded policy) however many threads ask first
            if self._cache is None:
                from gaudp.evaluate.replay import ReplayCache
                from workbench.app.record_io import load_record, save_record

                self._cache = ReplayCache(
                    self.cache_dir, lambda rec, path: save_record(rec, path, compress=True), load_record
                )
            return self._cache

    def replay(self, ckpt: Path, seed: int, protocol):
        """The episode `seed` of `ckpt` under `protocol`: from the cache, else simulated and filed."""
        from gaudp.evaluate.policy_source import uses_reconstructor
        from gaudp.policy.checkpoint import read_meta

        depth = not uses_reconstructor(read_meta(Path(ckpt)))
        return self._replays().get(
            ckpt, seed, protocol, depth=depth, finish=add_depth_field if depth else None
        )

    def open(self, cell, seed: int):
        """Replay episode `seed` of `cell` with the cell's checkpoint under the cell's protocol; the record's
        meta["replay"] says which checkpoint ran and whether the outcome matches the log."""
        from gaudp.evaluate.replay import Protocol

        logged = cell.episode(seed)
        if logged is None:
            raise BadInputError(f"seed {seed}: not an episode of {cell.name}", field="seed")
        ck = self.checkpoint(cell)
        rep = self.replay(ck.path, seed, Protocol.of_result(cell.result))
        info = rep.record.meta.setdefault("replay", {})
        info.update(
            {
                "cell": cell.name,
                "label": f"{cell.method}{'@' + cell.protocol if cell.protocol else ''} ({cell.plan})",
                "checkpoint": ck.describe(self.root),
                "rule": ck.rule,
                "logged": {
                    "success": logged.success,
                    "steps": logged.steps,
                    "first_success_step": logged.first_success_step,
                },
                "matches": bool(
                    rep.record.success == logged.success and rep.record.meta.get("steps") == logged.steps
                ),
                "cache": str(rep.path),
                "cached": rep.cached,
                "seconds": rep.seconds,
            }
        )
        return rep

    # --------------------------------------------------------------------------------------- rollouts
    def table_cell_of(self, ckpt: Path, task: str):
        """The evaluated cell a rollout of `ckpt` reproduces: of `task`'s unperturbed cells of their plan's
        main protocol, one that ran `ckpt`, or the run `ckpt` is the float16 export of, or whose replays load
        `ckpt` as the evaluated checkpoint or its export; the most episodes, then the first by name. None
        where no cell evaluated it (its rollouts then run at the policy's own settings)."""
        from gaudp.evaluate.resolve import checkpoint_identity

        ident = checkpoint_identity(ckpt)
        if ident is None:
            return None
        path, exported_from = ident

        def ran(cell) -> bool:
            recorded = cell.result.get("ckpt")
            if recorded and exported_from and os.path.normpath(recorded) == os.path.normpath(exported_from):
                return True
            try:
                ck = self.checkpoint(cell)
            except BadInputError:  # its checkpoint is not on this machine
                return False
            return ck.path == path and (ck.evaluated or ck.export_of_evaluated)

        found = [
            c
            for c in self.cells()
            if c.task == task and not c.protocol and not c.result.get("robustness") and ran(c)
        ]
        return min(found, key=lambda c: (-c.episodes, c.name), default=None)

    def rollout(self, ckpt: Path, seed: int, cell) -> EpisodeRecord:
        """Episode `seed` of `ckpt` under `cell`'s protocol (cached like any replay): for a seed the cell
        evaluated, the table's own episode. Its meta["rollout_note"] says which protocol ran and, for such a
        seed, whether the outcome matches the cell's log."""
        from gaudp.evaluate.replay import Protocol
        from gaudp.evaluate.resolve import checkpoint_identity

        ident = checkpoint_identity(ckpt)  # a run folder replays, and is cached as, its latest checkpoint
        protocol = Protocol.of_result(cell.result)
        rep = self.replay(ident[0] if ident is not None else ckpt, seed, protocol)
        record = rep.record
        note = f"Under the protocol of `{cell.name}` ({protocol.describe()})"
        logged = cell.episode(seed)
        if logged is None:
            note += f"; seed {seed} is not one of its episodes"
        else:
            same = record.success == logged.success and record.meta.get("steps") == logged.steps
            was = "success" if logged.success else "failure"
            note += f"; it logged {was} in {logged.steps} steps: {'matches' if same else 'differs'}"
        record.meta["rollout_note"] = note + ("; loaded from the replay cache." if rep.cached else ".")
        return record

    # ---------------------------------------------------------------------------------------- compare
    def policies(self, task: str) -> list[PolicyChoice]:
        """Every policy of `task` a comparison may pick: each evaluated cell, then each shipped checkpoint of
        the task (checkpoints/*_<task>_*) that no cell already resolves to."""
        from gaudp.evaluate.replay import Protocol

        out: list[PolicyChoice] = []
        for cell in self.cells():
            if cell.task != task:
                continue
            try:
                ck = self.checkpoint(cell)
            except BadInputError:  # a cell with no checkpoint here cannot be replayed: not offered
                continue
            proto = f"@{cell.protocol}" if cell.protocol else ""
            out.append(
                PolicyChoice(
                    f"{cell.method}{proto} ({cell.plan}) · {self.shown(ck.path)}",
                    task,
                    ck.path,
                    Protocol.of_result(cell.result),
                    ck.describe(self.root),
                    cell,
                )
            )
        used = {c.ckpt for c in out}
        for d in sorted((self.root / "checkpoints").glob(f"*_{task}_*")):
            if d.resolve() in used or not (d / "meta.json").is_file():
                continue
            out.append(
                PolicyChoice(
                    f"{d.name} · the other policy's protocol",
                    task,
                    d.resolve(),
                    None,
                    f"`{self.shown(d)}` (a shipped checkpoint; no evaluation of it here)",
                )
            )
        return out

    def compare(self, a: PolicyChoice, b: PolicyChoice, seed: int):
        """(replay of a, replay of b) on the same seed; a policy without a protocol of its own runs under the
        other's (both without one: the eval's defaults)."""
        from gaudp.evaluate.replay import Protocol

        if a.task != b.task:
            raise BadInputError(
                f"compare: A is a {a.task} policy and B a {b.task} one; pick two of the same task"
            )
        fallback = a.protocol or b.protocol or Protocol(a.task)
        ra = self.replay(a.ckpt, seed, a.protocol or fallback)
        rb = self.replay(b.ckpt, seed, b.protocol or fallback)
        for rep, choice in ((ra, a), (rb, b)):
            rep.record.meta.setdefault("replay", {}).update(
                {"label": choice.label, "checkpoint": choice.note}
            )
        return ra, rb
