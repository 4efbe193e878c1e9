"""An evaluation's summary: results.json (rate, Wilson interval, steps to success, calls/s, what was evaluated
and what its training cost) and the same as a one-row markdown table (results.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from gaudp.evaluate.stats import summarize_episodes
from gaudp.io import package_versions

if TYPE_CHECKING:
    from gaudp.evaluate.eval import EvalConfig


def train_info(ckpt_dir: Path | None) -> dict:
    """Training cost from the run directory next to the checkpoint (sum of step times in metrics.jsonl)."""
    if ckpt_dir is None:
        return {}
    for run in (ckpt_dir.parent.parent, ckpt_dir.parent):
        m = run / "metrics.jsonl"
        if m.is_file():
            from gaudp.training.metrics import MetricsLog

            rows = MetricsLog(m).records()
            total = sum(float(r.get("step_time_s", 0.0)) for r in rows)
            steps = max((int(r.get("step", 0)) for r in rows), default=0)
            return {"train_hours": total / 3600.0, "train_steps": steps, "run_dir": str(run)}
    return {}


def build_summary(
    cfg: EvalConfig,
    ident: dict,
    rows: list[dict],
    meta: dict,
    ckpt_dir: Path | None,
    notes: list[str],
    wall_s: float,
) -> dict:
    from gaudp.training.device import resolve_device

    s = summarize_episodes(rows)
    info: dict[str, Any] = {
        **ident,
        "seed_start": cfg.seed_start,
        "seed_end": cfg.seed_start + cfg.episodes - 1,
        "policy_kind": meta.get("policy_kind", ident["source"]),
        "ablation": meta.get("ablation", "none"),
        "num_arms": meta.get("num_arms"),
        "image_size": meta.get("image_size"),
        "train_step": meta.get("step"),
        "train_recipe": meta.get("train_recipe"),  # None: a checkpoint saved before it was recorded
        **s,
        "notes": notes,
        "eval_wall_s_this_run": wall_s,
        "device": str(resolve_device(cfg.device)) if ident["source"] == "policy" else "cpu",
        "package_versions": package_versions(),
    }
    if ckpt_dir is not None:  # the policy's parameter count is in the identity
        info.update(train_info(ckpt_dir))
    return info


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def results_markdown(s: dict) -> str:
    lo, hi = s["wilson95"]
    calls = s.get("policy_calls_per_s")
    steps = s.get("mean_steps_to_success")
    rob = ", ".join(s.get("robustness") or []) or "none"
    head = "| task | source | episodes | success | 95% Wilson | mean steps to success | policy calls/s | robustness |"
    row = (
        f"| {s['task']} | {s['policy_kind']}{'' if s['ablation'] == 'none' else '/' + s['ablation']} | "
        f"{s['episodes']} (seeds {s['seed_start']}-{s['seed_end']}) | {s['successes']}/{s['episodes']} = "
        f"{_pct(s['success_rate'])} | [{_pct(lo)}, {_pct(hi)}] | {'-' if steps is None else f'{steps:.1f}'} | "
        f"{'-' if calls is None else f'{calls:.2f}'} | {rob} |"
    )
    lines = [head, "|" + "---|" * 8, row]
    if s.get("notes"):
        lines += ["", *[f"- {n}" for n in s["notes"]]]
    return "\n".join(lines) + "\n"
