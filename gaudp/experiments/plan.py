"""An experiment plan: tasks x methods and the recipe of every stage, read from a TOML file in plans/.

A plan is data, not code: the runner (gaudp.experiments.runner) turns it into a graph of jobs (one expert
store and one reconstructor finetune per task, one train / eval / export per cell), each a
`gaudp-workbench` command that already resumes by itself. Every field is documented here and validated by
name when the file is read, so a typo fails before any job starts.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from gaudp.choices import EXPORT_DTYPES
from gaudp.config import PRESET_NAMES
from gaudp.errors import BadInputError
from gaudp.variants import POLICY_KINDS, variant_named


@dataclass
class CollectStage:
    """Expert demonstrations per task. episodes: successful demos stored; seed_start: first expert seed
    (evaluation seeds must not overlap); profile: render profile; workers: processes for one store."""

    episodes: int = 50
    seed_start: int = 0
    profile: str = "fast"
    workers: int = 1


# the export dtypes a reconstructor or policy may ship in: every one but float32 (no smaller than the
# training's own)
STORAGES = tuple(d for d in EXPORT_DTYPES if d != "float32")
# gaudp.recon.train.RECIPES, restated so reading a plan stays free of torch (a test keeps the two equal)
RECON_RECIPES = ("paper", "supervised")


@dataclass
class ReconStage:
    """The frozen reconstructor GauDP variants use, finetuned per task from `init` on that task's demos
    (finetune steps = `steps`; 0 reuses `init` unchanged). The loss weights are train-recon finetune's.
    recipe: train-recon's --recipe, "supervised" (adds a pose loss; what `init`'s own stages used) or
    "paper" (GauDP eq. 4, L_rgb + alpha * L_depth). checkpoints: task -> a reconstructor used as it is for
    that task (no finetune job), e.g. the shipped one that was itself finetuned on the task's demos.
    compare_to: a reconstructor (e.g. the pretrained one) that `compare` scores beside each task's on
    `heldout_episodes` fresh expert episodes from seed `heldout_seed_start` (seeds no training, finetune or
    evaluation uses), reference views, global camera and a novel camera apart; empty: no comparison."""

    init: str = "checkpoints/recon_slim_cpu"
    steps: int = 1000
    alpha_depth: float = 0.5
    ssim_weight: float = 0.5
    aniso_weight: float = 0.1
    preset: str = ""  # empty: the plan's preset
    recipe: str = "supervised"
    checkpoints: dict[str, str] = field(default_factory=dict)
    compare_to: str = ""
    heldout_episodes: int = 4
    heldout_seed_start: int = 5000

    def __post_init__(self) -> None:
        if self.heldout_episodes < 1:
            raise BadInputError(f"[recon] heldout_episodes: must be >= 1, got {self.heldout_episodes}")
        if self.recipe not in RECON_RECIPES:
            raise BadInputError(
                f"[recon] recipe: expected one of {', '.join(RECON_RECIPES)}, got {self.recipe!r}"
            )


@dataclass
class TrainStage:
    """Policy training: one recipe for every method (the paper's protocol). steps 0: the preset's.
    set: config overrides given to every training as `train --set KEY=VALUE` (policy fields such as
    image_dropout or "unet.down_dims", training fields as "train.weight_decay"; a nested TOML table is read
    as dotted keys), for a probe's recipe; the paper's tables leave it empty."""

    steps: int = 0
    seed: int = 0
    batch_size: int = 0  # 0: the preset's
    set: dict[str, Any] = field(default_factory=dict)

    @property
    def overrides(self) -> dict[str, Any]:
        """`set` as dotted keys: {"unet": {"down_dims": [..]}} -> {"unet.down_dims": [..]}."""

        def flat(d: dict, at: str) -> dict[str, Any]:
            out: dict[str, Any] = {}
            for k, v in d.items():
                out |= flat(v, f"{at}{k}.") if isinstance(v, dict) else {f"{at}{k}": v}
            return out

        return flat(self.set, "")


@dataclass
class EvalStage:
    """Closed-loop evaluation on seeds seed_start .. seed_start + episodes - 1, judged by the task's own
    success predicate. inference_steps: denoising steps per method kind (missing kind: the policy's own);
    max_steps 0: the task's own limit; step_cap k > 0: episodes stop at ceil(k x the task's longest training
    demo) where that is below its limit (gaudp.evaluate.step_cap; not with max_steps), and an evaluation
    that ran to the task's limit stands for it; workers: processes per cell. name: empty for a plan's main
    protocol, else a suffix (results/<plan>/<task>/<method>@<name>) for a second protocol in `[[eval]]`.
    methods: the plan's methods this protocol evaluates (empty: all of them), so a costly protocol can
    measure a subset."""

    name: str = ""
    episodes: int = 100
    seed_start: int = 1000
    inference_steps: dict[str, int] = field(default_factory=dict)
    max_steps: int = 0
    step_cap: float = 0.0
    workers: int = 1
    methods: list[str] = field(default_factory=list)
    robustness: list[str] = field(default_factory=list)


@dataclass
class ExportStage:
    """Exports into `out` (e.g. checkpoints/) for the listed methods, with their reconstructor.
    recon_storage, policy_storage: how the reconstructor's and the policy's large tensors are stored, float16
    or int8 (half the size; see gaudp.export). The table's cells evaluate their training's own weights, or
    the shipped checkpoint a [checkpoints] entry names, whatever a new export stores. An export folder
    already in `out` counts as done whatever its storage: exports are committed, and writing one again would
    only grow the repository."""

    methods: list[str] = field(default_factory=list)
    out: str = "checkpoints"
    recon_storage: str = "float16"
    policy_storage: str = "float16"


@dataclass
class RelianceStage:
    """`gaudp-workbench reliance` on each listed method's trained policy: how far its actions move when one
    input (images, state, Gaussian grids, clouds) is taken from another window, against two noise seeds, on
    `windows` windows of the held-out store ([recon] heldout_episodes from heldout_seed_start) with the main
    protocol's denoising steps. It tells whether a cell measured the method or a policy that ignores an
    input (results/<plan>/<task>/<method>/reliance.json). It rides along with a training that is in the work
    directory (or, for a fixed checkpoint, whenever the held-out store can be collected) and never makes the
    runner train a policy, even when `--only` names it."""

    methods: list[str] = field(default_factory=list)
    windows: int = 16


@dataclass
class Plan:
    """name: the results folder (results/<name>/<task>/<method>/); preset: tiny | cpu | paper; tasks and
    methods (variant names such as dp, dp3/xyzrgb, gaudp/unify_coords) span the cells. eval: one protocol
    ([eval]) or several ([[eval]], each named). checkpoints: "task/method" -> an existing policy checkpoint
    the cell evaluates instead of training one. shares: another plan's name whose work directory this one
    uses (runs/experiments/<shares> by default), so its expert stores and reconstructors are reused and
    every method of both plans trains on the same demos."""

    name: str
    preset: str
    tasks: list[str]
    methods: list[str]
    collect: CollectStage = field(default_factory=CollectStage)
    recon: ReconStage = field(default_factory=ReconStage)
    train: TrainStage = field(default_factory=TrainStage)
    eval: list[EvalStage] = field(default_factory=lambda: [EvalStage()])
    export: ExportStage = field(default_factory=ExportStage)
    reliance: RelianceStage = field(default_factory=RelianceStage)
    checkpoints: dict[str, str] = field(default_factory=dict)
    shares: str = ""
    path: str = ""

    @property
    def workdir_name(self) -> str:
        """The folder under runs/experiments/ this plan works in by default."""
        return self.shares or self.name

    @property
    def uses_heldout(self) -> bool:
        """A held-out expert store per task is collected: for the reconstructor comparison or reliance."""
        return (
            bool(self.reliance.methods)
            or bool(self.recon.compare_to)
            and any(variant_named(m).uses_gaussians for m in self.methods)
        )

    @property
    def cells(self) -> list[tuple[str, str]]:
        return [(t, m) for t in self.tasks for m in self.methods]


_STAGES = {
    "collect": CollectStage,
    "recon": ReconStage,
    "train": TrainStage,
    "eval": EvalStage,
    "export": ExportStage,
    "reliance": RelianceStage,
}


def _type_error(value: Any, hint: Any) -> str:
    """Why a TOML value does not fit a field's annotation ('' where it does): whole numbers for int (true
    is not one), any number for float, strings, booleans, lists and tables checked entry by entry."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return ""
    if origin in (typing.Union, types.UnionType):
        return "" if any(not _type_error(value, a) for a in args) else f"expected {_type_name(hint)}"
    if origin is list:
        if not isinstance(value, list):
            return f"expected a list, got {value!r}"
        return next((f"entry {v!r}: {e}" for v in value if (e := _type_error(v, args[0]))), "")
    if origin is dict:
        if not isinstance(value, dict):
            return f"expected a table, got {value!r}"
        return next((f"{k} = {v!r}: {e}" for k, v in value.items() if (e := _type_error(v, args[1]))), "")
    if dataclasses.is_dataclass(hint):
        return "" if isinstance(value, hint) else f"expected a table, got {value!r}"
    ok = {
        int: lambda v: type(v) is int,
        float: lambda v: type(v) in (int, float),
        str: lambda v: isinstance(v, str),
        bool: lambda v: isinstance(v, bool),
    }.get(hint)
    return "" if ok is None or ok(value) else f"expected {_type_name(hint)}, got {value!r}"


def _type_name(hint: Any) -> str:
    names = {int: "a whole number", float: "a number", str: "a string", bool: "true or false"}
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint))
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _build(cls, data: dict, where: str):
    if not isinstance(data, dict):
        raise BadInputError(f"{where}: expected a table of fields, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise BadInputError(
            f"{where}: unknown field(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}"
        )
    hints = typing.get_type_hints(cls)
    for name, value in data.items():
        if problem := _type_error(value, hints[name]):
            raise BadInputError(f"{where} {name}: {problem}")
    try:
        return cls(**data)
    except TypeError as e:
        raise BadInputError(f"{where}: {e}") from None


def load_plan(path: str | os.PathLike) -> Plan:
    """Read and validate a plan file; every problem is one line naming the file and the field."""
    from gaudp.evaluate.robustness import check_perturbations
    from gaudp.evaluate.step_cap import check_step_cap
    from gaudp.sim import check_task
    from gaudp.sim.spec import expert_seed_budget

    path = Path(path)
    if path.is_dir() or (not path.exists() and path.with_suffix(".toml").exists()):
        path = path / "plan.toml" if path.is_dir() else path.with_suffix(".toml")
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise BadInputError(f"PLAN {path}: cannot read ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise BadInputError(f"PLAN {path}: not valid TOML ({e})") from None
    evals = data.pop("eval", {})
    stages = {k: _build(cls, data.pop(k, {}), f"{path} [{k}]") for k, cls in _STAGES.items() if k != "eval"}
    stages["eval"] = [
        _build(EvalStage, e, f"{path} [eval]") for e in (evals if isinstance(evals, list) else [evals])
    ]
    plan = _build(Plan, {**data, **stages, "path": str(path)}, str(path))
    if plan.preset not in PRESET_NAMES:
        raise BadInputError(f"{path}: preset {plan.preset!r} is not one of {', '.join(PRESET_NAMES)}")
    if not plan.tasks or not plan.methods:
        raise BadInputError(f"{path}: tasks and methods must each list at least one entry")
    for t in plan.tasks:
        try:
            check_task(t)
        except BadInputError as e:
            raise BadInputError(f"{path} tasks: {e}") from None
    for m in [*plan.methods, *plan.export.methods]:
        try:
            variant_named(m)
        except BadInputError as e:
            raise BadInputError(f"{path}: method {m!r}: {e}") from None
    for key in ("recon_storage", "policy_storage"):
        if getattr(plan.export, key) not in STORAGES:
            raise BadInputError(
                f"{path} [export]: {key} {getattr(plan.export, key)!r} is not one of " + ", ".join(STORAGES)
            )
    for stage in ("export", "reliance"):
        missing = [m for m in getattr(plan, stage).methods if m not in plan.methods]
        if missing:
            raise BadInputError(f"{path} [{stage}]: methods {missing} are not in the plan's methods")
    if not isinstance(plan.reliance.windows, int) or plan.reliance.windows < 2:
        raise BadInputError(f"{path} [reliance] windows: need >= 2 (each is swapped with the next)")
    for e in plan.eval:
        stray = [m for m in e.methods if m not in plan.methods]
        if stray:
            raise BadInputError(
                f"{path} [eval {e.name or 'main'}]: methods {stray} are not in the plan's methods"
            )
    for e in plan.eval:
        where = f"{path} [eval {e.name or 'main'}]"
        stray = sorted(set(e.inference_steps) - set(POLICY_KINDS))
        if stray:  # a misspelt kind would quietly run that policy's own (often 10x costlier) sampler
            raise BadInputError(
                f"{where} inference_steps: {stray} are not policy kinds; valid: {', '.join(POLICY_KINDS)}"
            )
        bad = {k: n for k, n in e.inference_steps.items() if type(n) is not int or n < 1}  # true is an int
        if bad:
            raise BadInputError(f"{where} inference_steps: need whole numbers >= 1, got {bad}")
        try:
            e.robustness = list(check_perturbations(e.robustness))
        except BadInputError as err:
            raise BadInputError(f"{path} [eval {e.name or 'main'}]: {err}") from None
        if e.step_cap and e.max_steps:
            raise BadInputError(f"{path} [eval {e.name or 'main'}]: give max_steps or step_cap, not both")
        if e.step_cap:
            try:
                check_step_cap(e.step_cap)
            except BadInputError as err:
                raise BadInputError(f"{path} [eval {e.name or 'main'}] step_cap: {err}") from None
        if e.robustness and not e.name:
            raise BadInputError(f"{path} [eval]: a perturbed protocol (robustness) needs a name")
    names = [e.name for e in plan.eval]
    if len(set(names)) != len(names):
        raise BadInputError(f"{path} [[eval]]: protocols need distinct names, got {names}")
    stray = sorted(set(plan.recon.checkpoints) - set(plan.tasks))
    if stray:
        raise BadInputError(f"{path} [recon] checkpoints: {stray} are not tasks of this plan")
    bad = sorted(set(plan.checkpoints) - {f"{t}/{m}" for t, m in plan.cells})
    if bad:
        raise BadInputError(f"{path} [checkpoints]: {bad} are not cells (task/method) of this plan")
    for name, n in (
        ("collect.episodes", plan.collect.episodes),
        *(("eval.episodes", e.episodes) for e in plan.eval),
    ):
        if n < 1:
            raise BadInputError(f"{path}: {name} must be >= 1, got {n}")
    expert_end = plan.collect.seed_start + expert_seed_budget(plan.collect.episodes)
    if plan.recon.compare_to or plan.reliance.methods:
        lo = plan.recon.heldout_seed_start
        hi = lo + expert_seed_budget(plan.recon.heldout_episodes)
        taken = [(plan.collect.seed_start, expert_end)]
        taken += [(e.seed_start, e.seed_start + e.episodes) for e in plan.eval]
        if any(lo < b and a < hi for a, b in taken):
            raise BadInputError(
                f"{path} [recon] heldout_seed_start: seeds from {lo} may reach the expert or evaluation "
                "seeds; move it up"
            )
    for e in plan.eval:
        if expert_end > e.seed_start:
            raise BadInputError(
                f"{path}: expert seeds from {plan.collect.seed_start} may reach the evaluation "
                f"seeds from {e.seed_start}; move eval.seed_start up"
            )
    return plan
