"""The reconstructor's recipe and position head, measured on one budget: pretrain on procedural scenes, finetune
on a task's demos, and `compare` the pretrained and the finetuned model on fresh-seed episodes (reference views,
global camera, a novel camera), for each (recipe, head) in VARIANTS.

- recipe "paper": RGB rendering losses only at pretraining, L_rgb + alpha * L_depth at finetuning (GauDP eq. 4);
  "supervised": depth and a pose loss at both stages (what the shipped reconstructors used).
- head "pose_depth": views 1.. predict depth along their rays and a pose to view 0 (what GauDP's agent-frame
  dispatch needs); "xyz": NoPoSplat's point map, every view's centres straight in view 0's frame.

Every step is a CLI command that resumes its own run, so rerunning the script finishes what a stop cut short;
a finished step (its final checkpoint or compare.json present) is skipped. Results: OUT/<recipe>-<head>/compare.json
and OUT/README.md, the table the README quotes.

    .venv/bin/python scripts/recon_study.py --data STORE --heldout HELDOUT_STORE [--workdir runs/recon-study]
        [--out results/recon-study] [--pretrain-steps 1500] [--finetune-steps 1000] [--num-scenes 1000]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scripts._cli_step import run  # noqa: E402

VARIANTS = (("paper", "pose_depth"), ("paper", "xyz"), ("supervised", "pose_depth"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="the task's expert store (finetuning)")
    ap.add_argument("--heldout", type=Path, required=True, help="a store of seeds no step trains on")
    ap.add_argument("--workdir", type=Path, default=Path("runs/recon-study"))
    ap.add_argument("--out", type=Path, default=Path("results/recon-study"))
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--pretrain-steps", type=int, default=1500)
    ap.add_argument("--finetune-steps", type=int, default=1000)
    ap.add_argument("--num-scenes", type=int, default=1000)
    ap.add_argument(
        "--alpha-depth",
        type=float,
        default=0.5,
        help="finetuning's depth weight (and pretraining's, supervised)",
    )
    ap.add_argument(
        "--variants", default=",".join(f"{r}-{h}" for r, h in VARIANTS), help="recipe-head, comma-separated"
    )
    args = ap.parse_args()
    w, logs = args.workdir, args.workdir / "logs"
    scenes = w / "scenes"
    common = ["--preset", args.preset, "--threads", "1", "--no-progress"]
    rows = []
    for name in args.variants.split(","):
        recipe, _, head = name.partition("-")
        if (recipe, head) not in VARIANTS:
            sys.exit(
                f"error: --variants: {name!r} is not one of {', '.join(f'{r}-{h}' for r, h in VARIANTS)}"
            )
        pre, fin, cmp = w / name / "pretrain", w / name / "finetune", w / name / "compare"
        if not (pre / "final.ckpt").exists():
            argv = ["train-recon", "pretrain", "--scenes", str(scenes), "--out", str(pre), "--recipe", recipe]
            argv += ["--num-scenes", str(args.num_scenes), "--steps", str(args.pretrain_steps)]
            argv += ["--other-views", head, *common]
            argv += ["--alpha-depth", str(args.alpha_depth)] if recipe == "supervised" else []
            run(argv, logs / f"{name}-pretrain.log")
        if not (fin / "final.ckpt").exists():
            argv = ["train-recon", "finetune", "--init", str(pre / "final.ckpt"), "--data", str(args.data)]
            argv += ["--out", str(fin), "--recipe", recipe, "--steps", str(args.finetune_steps)]
            argv += ["--alpha-depth", str(args.alpha_depth), *common]
            run(argv, logs / f"{name}-finetune.log")
        if not (cmp / "compare.json").exists():
            argv = ["compare", "--a", str(pre / "final.ckpt"), "--b", str(fin / "final.ckpt")]
            argv += ["--data", str(args.heldout), "--out", str(cmp), "--images", "2"]
            run(argv, logs / f"{name}-compare.log")
        dst = args.out / name
        dst.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(cmp / "compare.json", dst / "compare.json")
        rows.append((recipe, head, json.loads((cmp / "compare.json").read_text())))
    write_table(rows, args)


def write_table(rows: list[tuple[str, str, dict]], args) -> None:
    def pair(t: dict, view: str) -> str:
        p, s = t.get(f"psnr_{view}"), t.get(f"ssim_{view}")
        return "-" if p is None or s is None else f"{p:.2f} / {s:.3f}"

    lines = [
        f"Reconstructor recipes and heads at the `{args.preset}` preset: {args.pretrain_steps} pretraining steps on "
        f"{args.num_scenes} procedural scenes, {args.finetune_steps} finetuning steps on `{args.data.name}`; "
        f"scored on the fresh-seed store `{args.heldout.name}`. PSNR / SSIM.",
        "",
        "| recipe | head | model | frames | reference views | global camera | novel camera | depth err ref / novel (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for recipe, head, c in rows:
        for stage, key in (("pretrained", "a"), ("finetuned", "b")):
            t = c["table"][key]
            d = " / ".join("-" if t.get(k) is None else f"{t[k]:.3f}" for k in ("depth_ref", "depth_novel"))
            lines.append(
                f"| {recipe} | {head} | {stage} | {c['frames']} | {pair(t, 'ref')} | {pair(t, 'global')} | "
                f"{pair(t, 'novel')} | {d} |"
            )
    (args.out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
