"""One reconstructor for every task, or one per task: measured on a plan's own stores and held-out episodes.

The joint model starts from the plan's reconstructor init and finetunes on every task's demos at once (each batch
from one task, tasks in equal shares), with the plan's recipe and as many steps as the per-task finetunes took
together. `compare` then scores it beside each task's own reconstructor on that task's held-out episodes
(reference views, global camera, novel camera, depth).

Every step is a CLI command that resumes its own run, so rerunning the script finishes what a stop cut short; a
finished step (its final checkpoint or compare.json present) is skipped. The plan's stores, held-out stores and
per-task reconstructors must exist (`gaudp-workbench reproduce PLAN --only 'recon-compare/*'` builds them).
Results: OUT/<task>/compare.json and OUT/README.md.

    .venv/bin/python scripts/recon_joint.py [--plan plans/cpu-main.toml] [--workdir runs/experiments/cpu-main]
        [--out results/recon-joint]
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


def main() -> None:
    from gaudp.experiments.plan import load_plan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", type=Path, default=ROOT / "plans" / "cpu-main.toml")
    ap.add_argument("--workdir", type=Path, default=None, help="the plan's work directory")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "recon-joint")
    args = ap.parse_args()
    plan = load_plan(args.plan)
    w = args.workdir or ROOT / "runs" / "experiments" / plan.workdir_name
    r, logs = plan.recon, w / "logs" / "recon-joint"
    joint = w / "recon" / "joint"
    own = {t: r.checkpoints.get(t) or str(w / "recon" / t / "final.ckpt") for t in plan.tasks}
    for t in plan.tasks:
        for need in (w / "data" / t, w / "heldout" / t, Path(own[t])):
            if not need.exists():
                sys.exit(f"error: {need} is missing: build it with `gaudp-workbench reproduce {args.plan}`")
    if not (joint / "final.ckpt").exists():
        argv = ["train-recon", "finetune", "--init", r.init, "--out", str(joint), "--preset", plan.preset]
        argv += [a for t in plan.tasks for a in ("--data", str(w / "data" / t))]
        argv += ["--steps", str(r.steps * len(plan.tasks)), "--alpha-depth", str(r.alpha_depth)]
        argv += ["--ssim-weight", str(r.ssim_weight), "--aniso-weight", str(r.aniso_weight)]
        argv += ["--recipe", r.recipe, "--threads", "1", "--no-progress"]
        run(argv, logs / "finetune.log")
    rows = []
    for t in plan.tasks:
        cmp = w / "recon-joint" / t
        if not (cmp / "compare.json").exists():
            argv = [
                "compare",
                "--a",
                own[t],
                "--b",
                str(joint / "final.ckpt"),
                "--data",
                str(w / "heldout" / t),
            ]
            argv += ["--out", str(cmp), "--images", "2", "--seed", "0"]
            run(argv, logs / f"compare-{t}.log")
        dst = args.out / t
        dst.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(cmp / "compare.json", dst / "compare.json")
        rows.append((t, json.loads((cmp / "compare.json").read_text())))
    write_table(rows, plan, args.out)


def write_table(rows: list[tuple[str, dict]], plan, out: Path) -> None:
    def cells(t: dict) -> str:
        views = ("ref", "global", "novel")
        psnr = " / ".join("-" if t.get(f"psnr_{v}") is None else f"{t[f'psnr_{v}']:.2f}" for v in views)
        depth = " / ".join("-" if t.get(f"depth_{v}") is None else f"{t[f'depth_{v}']:.3f}" for v in views)
        return f"{psnr} | {depth}"

    r = plan.recon
    lines = [
        f"One reconstructor for all of `{plan.name}`'s tasks against one per task, `{plan.preset}` preset. Both "
        f"start from `{r.init}` with the `{r.recipe}` recipe; each task's own took {r.steps} steps on its demos, "
        f"the joint one {r.steps * len(plan.tasks)} on all of them. Scored on each task's held-out episodes.",
        "",
        "| task | model | PSNR ref / global / novel | depth err ref / global / novel (m) |",
        "|---|---|---|---|",
    ]
    for task, c in rows:
        lines.append(f"| {task} | its own | {cells(c['table']['a'])} |")
        lines.append(f"| {task} | joint | {cells(c['table']['b'])} |")
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
