"""Which checkpoint replays an evaluated cell, when results.json may name a path from another machine.

results.json records the evaluated checkpoint as the eval saw it: an absolute path on the machine that ran
it, or one relative to the repository. The rule, first hit wins, each candidate a policy checkpoint of the
cell's task, kind and ablation:

1. the recorded path, as it is (relative paths from the repository root); when it lies in another git
   checkout that still exists (a second clone or worktree on this machine), this repository's own copy of
   it (rule 2) is tried first, so each checkout replays its own files;
2. the recorded path's tail under this repository (a clone in another folder: `/old/clone/checkpoints/x`
   is `checkpoints/x` here);
3. the plan's `[checkpoints]` entry for the cell (`plans/<plan>.toml`);
4. the shipped export `checkpoints/<kind>[-<ablation>]_<task>_<preset>`.

Rules 3 and 4 give a checkpoint other than the evaluated one; when its meta says it is the float16 export
of the evaluated run (`exported.from`), the UI says so, since float16 rounding can change a rollout. A
stand-in that is visibly another policy (trained for another number of steps, or the cell's policy trained
with a probe's config overrides) is never used: replaying it would show another policy's episodes under the
cell's name.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import tomllib

from gaudp.errors import BadInputError
from gaudp.io import checkout_relative, relative_to_root
from gaudp.variants import variant_name

RULES = ("recorded", "recorded, under this repository", "plan", "shipped")


@dataclass(frozen=True)
class ResolvedCheckpoint:
    """The checkpoint directory a replay loads and how it was found (`rule` is one of RULES)."""

    path: Path
    rule: str
    recorded: str | None  # results.json's `ckpt`
    exported_from: str | None  # the run this checkpoint is an export of (its meta's exported.from)

    @property
    def evaluated(self) -> bool:
        """Whether this is the checkpoint the eval ran (rules 1 and 2)."""
        return self.rule in RULES[:2]

    @property
    def export_of_evaluated(self) -> bool:
        """Whether this is a float16 export of the run the eval ran, found in its place (rules 3 and 4)."""
        return (
            not self.evaluated
            and self.exported_from is not None
            and self.recorded is not None
            and _same_path(self.exported_from, self.recorded)
        )

    def describe(self, root: Path | None = None) -> str:
        """One line for the UI: which checkpoint, why, and whether it is the evaluated one."""
        shown = f"`{relative_to_root(self.path, root)}`"
        if self.rule == RULES[0]:
            what = "the evaluated checkpoint (results.json `ckpt`)"
            return f"{shown}: {what}" + (", a float16 export" if self.exported_from else "")
        if self.rule == RULES[1]:
            return f"{shown}: the evaluated checkpoint, found in this repository (results.json names `{self.recorded}`)"
        where = "the plan's [checkpoints] entry" if self.rule == "plan" else "the shipped export"
        if self.export_of_evaluated:
            return (
                f"{shown} ({where}): the float16 export of the evaluated run `{self.recorded}`, which is not on "
                "this machine; float16 rounding can change an episode"
            )
        return (
            f"{shown} ({where}): not the evaluated checkpoint (`{self.recorded}` is not on this machine); "
            "episodes can differ from the log"
        )


def _same_path(a: str, b: str) -> bool:
    return os.path.normpath(a) == os.path.normpath(b)


def repository_of(path: str | os.PathLike) -> Path:
    """The nearest folder at or above `path` with plans/ or checkpoints/ in it (the repository the results
    belong to); the current directory when there is none."""
    p = Path(path).resolve()
    for d in (p, *p.parents):
        if (d / "plans").is_dir() or (d / "checkpoints").is_dir():
            return d
    return Path.cwd().resolve()


def _meta(path: Path) -> dict | None:
    """A policy checkpoint's meta.json, or None when `path` holds none (or an unreadable one)."""
    try:
        from gaudp.policy.checkpoint import resolve_checkpoint

        ckpt = resolve_checkpoint(path) if path.is_dir() else None
    except Exception:  # noqa: BLE001 - a broken candidate is skipped: the next rule may hold a good one
        return None
    if ckpt is None:
        return None
    try:
        meta = json.loads((ckpt / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    return {**meta, "__dir__": str(ckpt)} if meta.get("artifact") == "gaudp.policy" else None


def _fits(meta: dict, result: dict) -> bool:
    return (
        meta.get("task") == result.get("task")
        and meta.get("policy_kind") == result.get("policy_kind")
        and str(meta.get("ablation", "none")) == str(result.get("ablation", "none"))
    )


def _other_recipe(meta: dict, result: dict) -> str:
    """Why a stand-in checkpoint (rules 3 and 4) cannot replay the cell: trained for another number of steps,
    or the cell's policy was trained with a plan's [train] set overrides (a probe's recipe), which a meta does
    not record; '' where nothing says so. An export of the evaluated run itself always can."""
    exported = (meta.get("exported") or {}).get("from")
    if exported and result.get("ckpt") and _same_path(exported, result["ckpt"]):
        return ""
    step, trained = meta.get("step"), result.get("train_step")
    if step is not None and trained is not None and int(step) != int(trained):
        return f"{meta['__dir__']} was trained {step} steps, the evaluated policy {trained}"
    if (result.get("plan") or {}).get("train_set"):
        overrides = ", ".join(f"{k}={v}" for k, v in sorted(result["plan"]["train_set"].items()))
        return f"the evaluated policy was trained with {overrides}, which {meta['__dir__']} was not"
    return ""


def _plan_entry(result: dict, root: Path) -> Path | None:
    plan = result.get("plan") or {}
    path = root / "plans" / f"{plan.get('name')}.toml"
    if not plan.get("name") or not path.is_file():
        return None
    try:
        table = tomllib.loads(path.read_text()).get("checkpoints") or {}
    except (OSError, tomllib.TOMLDecodeError):
        return None
    entry = table.get(f"{result.get('task')}/{plan.get('method')}")
    return None if not entry else (Path(entry) if Path(entry).is_absolute() else root / entry)


def export_dirname(result: dict) -> str:
    """'gaudp-unify_coords_LiftBarrier-rf_cpu': where `export` (and a plan's [export]) puts a cell's policy."""
    from gaudp.experiments.jobs import export_name

    name = variant_name(str(result.get("policy_kind")), str(result.get("ablation", "none")))
    return export_name(name, str(result.get("task")), (result.get("plan") or {}).get("preset") or "cpu")


def candidates(result: dict, root: Path) -> list[tuple[str, Path]]:
    """(rule, path) in the order they are tried."""
    out: list[tuple[str, Path]] = []
    recorded = result.get("ckpt")
    if recorded:
        rec = Path(recorded)
        in_checkout = checkout_relative(rec) if rec.is_absolute() else None
        if in_checkout and not Path(in_checkout).is_absolute() and not rec.resolve().is_relative_to(root):
            out.append(
                (RULES[1], root / in_checkout)
            )  # another checkout of this repository: use our own copy
        out.append((RULES[0], rec if rec.is_absolute() else root / rec))
        parts = rec.parts[1:] if rec.is_absolute() else ()
        out += [(RULES[1], root.joinpath(*parts[i:])) for i in range(len(parts) - 1)]
    if (entry := _plan_entry(result, root)) is not None:
        out.append(("plan", entry))
    out.append(("shipped", root / "checkpoints" / export_dirname(result)))
    return out


def checkpoint_identity(path: str | os.PathLike) -> tuple[Path, str | None] | None:
    """(the policy checkpoint directory `path` loads, resolved; the run it is the export of, or None): what
    says which evaluated cells a checkpoint given by hand stands for. None where `path` holds no policy."""
    meta = _meta(Path(path))
    if meta is None:
        return None
    return Path(meta["__dir__"]).resolve(), (meta.get("exported") or {}).get("from")


def resolve_cell_checkpoint(
    result: dict, where: str | os.PathLike, root: str | os.PathLike | None = None
) -> ResolvedCheckpoint:
    """The checkpoint that replays the cell whose results.json (read into `result`) lies in `where`.

    root: the repository (default: `repository_of(where)`). A cell none of the rules finds is a one-line
    BadInputError naming its results.json.
    """
    root = Path(root).resolve() if root is not None else repository_of(where)
    refused = []  # stand-ins of the cell's task and kind that are another policy
    for rule, path in candidates(result, root):
        meta = _meta(path)
        if meta is None or not _fits(meta, result):
            continue
        if rule in RULES[2:] and (why := _other_recipe(meta, result)):
            refused.append(why)
            continue
        exported = (meta.get("exported") or {}).get("from")
        return ResolvedCheckpoint(Path(meta["__dir__"]).resolve(), rule, result.get("ckpt"), exported)
    if refused:
        raise BadInputError(
            f"{Path(where) / 'results.json'}: its checkpoint {result.get('ckpt')!r} is not on this machine, and "
            f"no other replays it: {'; '.join(refused)}"
        )
    raise BadInputError(
        f"{Path(where) / 'results.json'}: its checkpoint {result.get('ckpt')!r} is not on this "
        f"machine, and neither the plan's [checkpoints] entry nor checkpoints/{export_dirname(result)} "
        "holds this task's policy"
    )
