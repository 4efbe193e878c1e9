"""The paper's reconstruction table (pretrained NoPoSplat -> finetuned) beside each task's reconstructor
comparison that the runner published (<plan>/<task>/recon/compare.json).
"""

from __future__ import annotations

from pathlib import Path

from gaudp.sim import TASKS  # the one list of tasks: its order is the table's, each spec has its label

# the paper's reconstruction table (pretrained NoPoSplat vs finetuned on the tasks): PSNR, SSIM, LPIPS
PAPER_RECON = {"pretrained": (17.918, 0.580, 0.492), "finetuned": (23.424, 0.779, 0.148)}


def _model_label(path: str) -> str:
    """A checkpoint's name in a table: an export folder's name, or a run's file with its two parents."""
    p = Path(path)
    return "/".join(p.parts[-3:]) if p.suffix == ".ckpt" else p.name


def recon_table_markdown(compares: list[dict]) -> list[str]:
    """Per task, the pretrained model (a) and the task's reconstructor (b) at the reference views, the global
    camera and the novel camera, beside the paper's pretrained -> finetuned numbers."""

    def pair(row: dict, view: str) -> str:
        p, s_ = row.get(f"psnr_{view}"), row.get(f"ssim_{view}")
        return "-" if p is None or s_ is None else f"{p:.2f} / {s_:.3f}"

    pre, fin = PAPER_RECON["pretrained"], PAPER_RECON["finetuned"]
    role = {"a": "pretrained", "b": "the task's"}
    lines = [
        f"Paper (pretrained NoPoSplat -> finetuned, its tasks): PSNR {pre[0]} -> {fin[0]}, SSIM {pre[1]} -> "
        f"{fin[1]}, LPIPS {pre[2]} -> {fin[2]}. Ours: PSNR / SSIM on fresh-seed episodes no model trained on; the "
        "global camera is a render target at finetuning, the novel camera is one no training episode rendered.",
        "",
        "| task | model | episodes (frames) | reference views | global camera | novel camera | depth err ref / novel (m) | LPIPS novel |",
        "|---|---|---|---|---|---|---|---|",
    ]
    order = list(TASKS)
    for c in sorted(compares, key=lambda c: order.index(c["task"]) if c["task"] in TASKS else 99):
        for name in ("a", "b"):
            row = c["table"][name]
            d_ref, d_nov, lp = row.get("depth_ref"), row.get("depth_novel"), row.get("lpips_novel")
            depth = "-" if d_ref is None else f"{d_ref:.3f} / " + ("-" if d_nov is None else f"{d_nov:.3f}")
            lines.append(
                f"| {TASKS[c['task']].label if c['task'] in TASKS else c['task']} | {role[name]}: {_model_label(c[name])} | {len(c['episodes'])} "
                f"({c['frames']}) | {pair(row, 'ref')} | {pair(row, 'global')} | {pair(row, 'novel')} | {depth} | "
                f"{'unavailable' if lp is None else f'{lp:.3f}'} |"
            )
    return lines
