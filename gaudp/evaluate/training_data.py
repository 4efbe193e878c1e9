"""What an evaluation knows of a policy's training data: its store (the step cap is a multiple of its longest
demo) and its seeds (an evaluation on training seeds is not held out)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from gaudp.errors import BadInputError, GaudpError


def training_store(
    meta: dict, ckpt_dir: Path | None, train_data: str | os.PathLike | None = None
) -> tuple[Any, str]:
    """The policy's training store: an explicit one (which must open), else the path its checkpoint meta or
    run config.json records; (None, "") when none of those opens."""
    from gaudp.data import EpisodeStore

    if train_data:
        try:
            return EpisodeStore.open(train_data), str(train_data)
        except GaudpError as e:
            raise BadInputError(f"--train-data {train_data}: {e}", field="train_data") from None
    cands = []
    for d in (meta.get("data"), meta.get("data_path"), meta.get("store")):
        if isinstance(d, dict):
            d = d.get("path")
        if d:
            cands.append(d)
    if ckpt_dir is not None:
        for run_cfg in (ckpt_dir.parent.parent / "config.json", ckpt_dir.parent / "config.json"):
            if run_cfg.is_file():
                try:
                    rc = json.loads(run_cfg.read_text())
                except ValueError:
                    continue
                d = rc.get("data") or rc.get("data_path")
                if isinstance(d, dict):
                    d = d.get("path")
                if d:
                    cands.append(d)
    for c in cands:
        try:
            return EpisodeStore.open(c), str(c)
        except GaudpError:
            continue
    return None, ""


def training_seeds(
    meta: dict, ckpt_dir: Path | None, train_data: str | os.PathLike | None = None
) -> tuple[set[int] | None, str]:
    """Seeds the policy was trained on, from meta ("train_seeds" or a "data" store path), the run's
    config.json, or an explicit store; (None, "") when nothing records them."""
    if meta.get("train_seeds"):
        return {int(s) for s in meta["train_seeds"]}, "checkpoint meta"
    store, where = training_store(meta, ckpt_dir, train_data)
    if store is None:
        return None, ""
    return {int(e["seed"]) for e in store.episodes}, where
