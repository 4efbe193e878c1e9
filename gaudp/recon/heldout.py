"""Which store episodes a reconstructor never trained on: held out is a property of seeds, not of indices.

An episode is fixed by its task and seed (reset(seed) fixes the layout and the expert is deterministic),
so a model's training set is recorded as seeds per task: `trained_seeds` in a run's meta, for the whole
lineage (the init's seeds plus the run's own). A store episode whose (task, seed) is not among them is
held out, whichever store it sits in and at whatever index.

Metas written before seeds were recorded name a stage's training episodes by index into the store they
came from ("train_episodes" + "data"). Those indices are read through that store, or through a copy
passed as `train_data` when it has moved; the stage's init (or a slim model's teacher) adds its own
episodes when its checkpoint is still on disk (an ancestor no longer on disk adds nothing: the shipped
finetune stages all trained on one split). A record that cannot be read when a run starts is kept in
the new run's meta ("trained_unresolved") and read again when asked. A pretraining run ("stage":
"pretrain") saw procedural scenes only, so it trained on no episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gaudp.errors import GaudpError, MismatchError

_MAX_LINEAGE = 32  # init links followed; a longer (or cyclic) chain stops here


@dataclass
class TrainedSeeds:
    """seeds: task -> training seeds known here; unresolved: index records no reachable store maps to seeds
    ({"checkpoint", "data", "train_episodes"}; data None: the stage recorded no training episodes)."""

    seeds: dict[str, set[int]] = field(default_factory=dict)
    unresolved: list[dict[str, Any]] = field(default_factory=list)

    def add(self, task: str, seeds) -> None:
        self.seeds.setdefault(str(task), set()).update(int(s) for s in seeds)

    def merge(self, other: TrainedSeeds) -> None:
        for task, s in other.seeds.items():
            self.add(task, s)
        self.unresolved += [u for u in other.unresolved if u not in self.unresolved]

    def to_meta(self) -> dict[str, Any]:
        """What a run's meta records (JSON: sorted lists)."""
        return {
            "trained_seeds": {t: sorted(s) for t, s in sorted(self.seeds.items())},
            "trained_unresolved": list(self.unresolved),
        }


def _open_store(path):
    from gaudp.data.store import EpisodeStore

    try:
        return EpisodeStore.open(path)
    except (GaudpError, OSError):
        return None


def resolve_record(rec: dict[str, Any], train_data: str | Path | None = None) -> tuple[str, list[int]] | None:
    """An index record -> (task, seeds) through its own store, else through `train_data`; None if neither
    opens or holds those indices."""
    if rec.get("data") is None or rec.get("train_episodes") is None:
        return None
    idx = [int(e) for e in rec["train_episodes"]]
    for cand in (rec["data"], train_data):
        store = None if cand is None else _open_store(cand)
        if store is None or (idx and max(idx) >= len(store)):
            continue
        eps = store.episodes
        return store.spec.task, [int(eps[i]["seed"]) for i in idx]
    return None


def lineage(
    meta: dict[str, Any], path: str | None = None, train_data: str | Path | None = None, _depth: int = 0
) -> TrainedSeeds:
    """Every training seed a checkpoint's meta (and its ancestors') records, as far as this machine can
    tell; never raises. What cannot be told is in `.unresolved`."""
    from gaudp.recon.checkpoint import read_meta

    out = TrainedSeeds()
    if "trained_seeds" in meta:
        for task, seeds in (meta["trained_seeds"] or {}).items():
            out.add(task, seeds)
        for rec in meta.get("trained_unresolved") or []:
            got = resolve_record(rec, train_data)
            if got is None:
                out.unresolved.append(dict(rec))
            else:
                out.add(*got)
        return out
    if meta.get("train_episodes") is not None:
        rec = {
            "checkpoint": path,
            "data": meta.get("data"),
            "train_episodes": [int(e) for e in meta["train_episodes"]],
        }
        got = resolve_record(rec, train_data)
        if got is None:
            out.unresolved.append(rec)
        else:
            out.add(*got)
    elif meta.get("stage") != "pretrain":
        out.unresolved.append({"checkpoint": path, "data": None, "train_episodes": None})
    parent = meta.get("init") or meta.get("teacher")
    if parent and _depth < _MAX_LINEAGE:
        try:
            parent_meta = read_meta(parent)
        except GaudpError:
            parent_meta = None  # no longer on disk
        if parent_meta is not None:
            out.merge(lineage(parent_meta, str(parent), train_data, _depth + 1))
    return out


def run_lineage(init_meta: dict[str, Any], init_path: str, seeds: dict[str, Any]) -> dict[str, Any]:
    """The meta entries of a run that starts from `init` and trains on `seeds` (task -> seeds)."""
    out = lineage(init_meta, init_path)
    for task, task_seeds in seeds.items():
        out.add(task, task_seeds)
    return out.to_meta()


def trained_seeds(
    meta: dict[str, Any], name: str, path: str | Path, train_data: str | Path | None = None
) -> dict[str, set[int]]:
    """The training seeds of checkpoint `path` (`name`: its argument, e.g. "b"); a one-line error when some
    of its training episodes cannot be mapped to seeds here (naming `train_data` when a store would do)."""
    got = lineage(meta, str(path), train_data)
    if got.unresolved:
        rec = got.unresolved[0]
        who = rec.get("checkpoint") or str(path)
        if rec.get("data") is None:
            raise MismatchError(
                f"{who} records no training episodes, so which episodes it never saw is unknown", field=name
            )
        raise MismatchError(
            f"{who} records its {len(rec['train_episodes'])} training episodes as indices into "
            f"{rec['data']}, which cannot be opened here; pass that store (or a copy)",
            field="train_data",
        )
    return got.seeds


def heldout_by_seed(store, trained: list[dict[str, set[int]]]) -> list[int]:
    """Indices of the store's episodes whose seed no model in `trained` was trained on (for this task)."""
    task = store.spec.task
    used: set[int] = set()
    for t in trained:
        used |= t.get(task, set())
    return [i for i, e in enumerate(store.episodes) if int(e["seed"]) not in used]
