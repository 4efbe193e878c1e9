"""Input reliance: how far a trained policy's actions move when one of its inputs is taken from another moment.

A policy given an extra input can learn to ignore it. GauDP is DP plus Gaussian grids fused into its
images, so whether its grids are read at all decides whether a GauDP cell measures the method or a DP with
noise on its pixels. For evenly spaced windows of a store, each input the policy reads (its images, its
state, and what it derives from the observation: GauDP's dispatched grids, DP3's clouds) is replaced, alone,
by the same input of another window (the batch rolled by one), and the chunk is predicted again from the same
noise. Its change is set against the change between two noise seeds with every input kept: an input whose
swap moves the actions less than a new noise draw does is one the policy barely reads. A dense head has no
noise, so its inputs get no ratio.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from gaudp.errors import BadInputError
from gaudp.evaluate.open_loop import joint_change_rad, spaced_windows
from gaudp.evaluate.sources import check_inference_steps
from gaudp.policy.policy import GRIDS, POINTS, count_parameters
from gaudp.types import OBS_RGB, OBS_STATE

INPUT_NAMES = {OBS_RGB: "images", OBS_STATE: "state", GRIDS: "Gaussian grids", POINTS: "point clouds"}


@dataclass
class InputReliance:
    """Medians over the windows of the mean joint change per arm (rad, the L2 norm over an arm's 7 joint
    targets averaged over the Ta executed steps). noise_rad: two noise seeds, every input kept (0 for a dense
    head); inputs_rad: each input swapped alone; ratio: inputs_rad over noise_rad (None without noise).
    inference_steps: the denoising steps asked for (None: the policy's own); parameters: the policy's own
    parameter count, so a result of another architecture is not taken for this policy's."""

    store: str
    method: str  # the policy's variant name (gaudp.variants)
    task: str
    seeds: list[int]  # the episodes' expert seeds
    windows: int
    noise_rad: float
    inputs_rad: dict[str, float]
    ratio: dict[str, float | None]
    inference_steps: int | None = None
    parameters: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@torch.no_grad()
def input_reliance(
    policy,
    store,
    *,
    windows: int = 16,
    episodes: list[int] | None = None,
    inference_steps: int | None = None,
    seed: int = 0,
) -> InputReliance:
    """`windows` evenly spaced windows of the store's `episodes` (default all) -> InputReliance. The policy is
    put in eval mode; its derived inputs are computed once, so swapping the images leaves the grids that came
    from them in place (each input is measured apart)."""
    cfg = policy.cfg
    if windows < 2:
        raise BadInputError(f"expected >= 2 (one is swapped with another), got {windows}", field="windows")
    if inference_steps is not None:
        inference_steps = check_inference_steps(cfg, inference_steps)
    store, ids, obs = spaced_windows(policy, store, windows, episodes)
    policy.eval()
    obs |= policy.derived_inputs(obs)
    kwargs = {"num_inference_steps": inference_steps} if cfg.head == "diffusion" else {}

    def chunk(o: dict, noise_seed: int) -> torch.Tensor:
        # on the CPU whatever the policy's device: the same noise on CPU and GPU
        return policy.predict_chunk(o, torch.Generator().manual_seed(noise_seed), **kwargs).float().cpu()

    def change(a: torch.Tensor, b: torch.Tensor) -> float:
        return float(joint_change_rad(a, b, cfg.num_arms).mean(1).median())

    kept = chunk(obs, seed)
    noise = change(kept, chunk(obs, seed + 1)) if cfg.head == "diffusion" else 0.0
    # the images only where the encoder reads them (DP3 reads colour through its clouds, "w/o Image" only
    # through its grids)
    read = [k for k in (OBS_RGB, OBS_STATE, GRIDS, POINTS) if k in obs and (k != OBS_RGB or cfg.uses_image)]
    inputs = {INPUT_NAMES[k]: change(kept, chunk({**obs, k: obs[k].roll(1, 0)}, seed)) for k in read}
    return InputReliance(
        store=str(store.path),
        method=cfg.variant.name,
        task=store.spec.task,
        seeds=[int(store.episodes[i]["seed"]) for i in ids],
        windows=windows,
        noise_rad=noise,
        inputs_rad=inputs,
        ratio={k: (v / noise if noise > 0 else None) for k, v in inputs.items()},
        inference_steps=inference_steps,
        parameters=count_parameters(policy),
    )


def reliance_line(run: dict) -> str:
    """'images 0.0768 rad (17× the noise), ..., Gaussian grids 0.0015 rad (0.33× the noise); two noise seeds
    0.0045 rad; 16 windows, 10 denoising steps': one run in a line."""
    parts = []
    for name, rad in run["inputs_rad"].items():
        ratio = run["ratio"].get(name)
        parts.append(f"{name} {rad:.4f} rad" + ("" if ratio is None else f" ({ratio:.2g}× the noise)"))
    dense = all(r is None for r in run["ratio"].values()) and not run["noise_rad"]
    noise = "no noise (a dense head)" if dense else f"two noise seeds {run['noise_rad']:.4f} rad"
    steps = run.get("inference_steps")
    how = f"{run['windows']} windows" + ("" if dense or steps is None else f", {steps} denoising steps")
    return f"{', '.join(parts)}; {noise}; {how}"


def reliance_table_markdown(runs: list[dict]) -> list[str]:
    """One row per committed reliance run (InputReliance.to_dict()): each input's change, and its multiple of
    the noise's; plan: the runner's plan that measured it ('-' for a `reliance --out` file). Rows in the
    result tables' order: task, then the paper's method order, then plan."""
    from gaudp.evaluate.tables import METHOD_ORDER, TASK_ORDER
    from gaudp.variants import variant_named

    def order(r: dict) -> tuple:
        task, label = r["task"], variant_named(r["method"]).label
        return (
            TASK_ORDER.index(task) if task in TASK_ORDER else len(TASK_ORDER),
            METHOD_ORDER.get(label, len(METHOD_ORDER)),
            label,
            r.get("plan", {}).get("name", ""),
        )

    names = [n for n in INPUT_NAMES.values() if any(n in r["inputs_rad"] for r in runs)]
    lines = [
        "| task | policy | plan | two noise seeds | " + " | ".join(names) + " |",
        "|---" * (4 + len(names)) + "|",
    ]
    for r in sorted(runs, key=order):  # the tables' task and method order
        cells = []
        for n in names:
            rad, ratio = r["inputs_rad"].get(n), r["ratio"].get(n)
            cells.append("-" if rad is None else f"{rad:.4f}" + ("" if ratio is None else f" ({ratio:.2g}×)"))
        lines.append(
            f"| {r['task']} | {variant_named(r['method']).label} | {r.get('plan', {}).get('name', '-')} "
            f"| {r['noise_rad']:.4f} | " + " | ".join(cells) + " |"
        )
    return lines
