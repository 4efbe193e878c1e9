"""Make the bundled sample that `make demo` serves: recordings/sample_<task>_seed<seed>.{npz,rrd}.

One episode on an evaluation seed (1000+), from a policy checkpoint when --ckpt is given (its predicted
chunk per arm at every policy call) or else the task's expert, then what GauDP sees: both reconstructors'
Gaussians every k-th step (pretrained / finetuned toggle), the finetuned model's dispatched grid per
agent, and the recon panel (input views, renders at the reference views and the novel global camera,
ground truth, PSNR / SSIM / LPIPS status). Files are kept under --max-mb each by reconstructing less often
(.npz) and logging fewer fields (.rrd); depth is kept only at the panel's reference step.

    .venv/bin/python scripts/make_sample_record.py --ckpt checkpoints/gaudp_LiftBarrier-rf_cpu \\
        --recon-a checkpoints/recon_pretrain_cpu --recon-b checkpoints/recon_slim_cpu
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recon-a", required=True, type=Path, help="reconstructor shown as `pretrained`")
    p.add_argument(
        "--recon-b", required=True, type=Path, help="reconstructor shown as `finetuned` (dispatched grids)"
    )
    p.add_argument(
        "--ckpt", type=Path, default=None, help="DP / GauDP policy run or checkpoint; default the expert"
    )
    p.add_argument("--task", default="LiftBarrier-rf")
    p.add_argument("--seed", type=int, default=1000, help="episode seed (1000-1099 are the evaluation seeds)")
    p.add_argument(
        "--every", type=int, default=4, help="reconstruct every k-th step (raised to fit --max-mb)"
    )
    p.add_argument("--reference-step", type=int, default=None, help="recon panel step (default: the middle)")
    p.add_argument("--max-steps", type=int, default=None, help="episode step limit (default: the task's)")
    p.add_argument(
        "--inference-steps",
        type=int,
        default=None,
        help="policy denoising steps (default: the checkpoint's; the README evaluates DDPM-10)",
    )
    p.add_argument("--max-mb", type=float, default=15.0, help="size cap per written file")
    p.add_argument("--out-dir", type=Path, default=ROOT / "recordings")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1 is ~4x faster per DP call than 2 on a shared 2-core box)",
    )
    p.add_argument(
        "--from-record",
        type=Path,
        default=None,
        help="reuse an earlier episode (.npz, e.g. a previous sample) instead of a new rollout",
    )
    return p.parse_args(argv)


def field_bytes(rec, i: int) -> int:
    """Compressed size of step i's Gaussian fields and grids (what one more reconstructed step costs)."""
    import io

    import numpy as np

    s = rec.steps[i]
    arrays = {f"{m}/{k}": v for m, g in s.info["gaussians_by_model"].items() for k, v in g.items()}
    arrays.update({f"d/{k}": v for k, v in (s.dispatched or {}).items()})
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.tell()


def main(argv: list[str] | None = None) -> int:
    import copy

    import numpy as np

    from gaudp.errors import GaudpError
    from gaudp.evaluate.episode import record_episode
    from gaudp.evaluate.recon_fields import add_reconstructions, load_models
    from workbench.app.record_io import save_record
    from workbench.rerun_log import write_rrd

    a = parse(argv)
    try:
        t0 = time.perf_counter()
        import torch

        torch.set_num_threads(max(1, a.threads))
        models = load_models({"pretrained": a.recon_a, "finetuned": a.recon_b}, device=a.device)
        if a.from_record is not None:
            from workbench.app.record_io import load_record

            episode = load_record(a.from_record)
            a.task, a.seed = episode.task, episode.seed
        else:
            episode = record_episode(
                a.task,
                a.seed,
                ckpt=a.ckpt,
                device=a.device,
                max_steps=a.max_steps,
                inference_steps=a.inference_steps,
            )
        t_roll = time.perf_counter() - t0
        print(
            f"[sample] {episode.source} on {a.task} seed {a.seed}: {'success' if episode.success else 'failure'} "
            f"in {episode.num_steps} steps ({t_roll:.0f} s)",
            flush=True,
        )
        ref = episode.num_steps // 2 if a.reference_step is None else a.reference_step
        a.out_dir.mkdir(parents=True, exist_ok=True)
        stem = a.out_dir / f"sample_{a.task}_seed{a.seed}"
        calls = [i for i, s in enumerate(episode.steps) if s.predicted_chunk is not None]
        period = int(np.gcd.reduce(np.diff(calls))) if len(calls) > 2 else 1
        every, limit = max(1, a.every), a.max_mb * 1e6
        while True:
            rec = add_reconstructions(copy.deepcopy(episode), models, every=every, reference_step=ref)
            for i, s in enumerate(rec.steps):  # depth only where the panel measured it
                if i != ref:
                    s.depth = {}
            rec.meta["recon"]["checkpoints"] = {"pretrained": str(a.recon_a), "finetuned": str(a.recon_b)}
            policy = (
                str(a.ckpt) if a.ckpt else (episode.meta.get("sample") or {}).get("policy", episode.source)
            )
            rec.meta["sample"] = {
                "policy": policy,
                "command": "python scripts/make_sample_record.py " + shlex.join(argv or sys.argv[1:]),
            }
            npz = save_record(rec, stem.with_suffix(".npz"), compress=True)
            size = npz.stat().st_size
            if size <= limit or every >= rec.num_steps:
                break
            # the rest of the file is frames and state; fit the fields into what the cap leaves
            fields = [i for i, s in enumerate(rec.steps) if s.info.get("gaussians_by_model")]
            per = field_bytes(rec, fields[0])
            room = 0.95 * limit - (size - per * len(fields))
            want = max(1, int(room // per)) if room > per else 1
            every = max(every * 2 if room <= per else every + 1, -(-rec.num_steps // want))
            every = -(-every // period) * period  # keep fields on policy calls
            print(
                f"[sample] {size / 1e6:.1f} MB > {a.max_mb} MB ({per / 1e3:.0f} kB per field): "
                f"reconstructing every {every} steps",
                flush=True,
            )
        rrd_every = 1
        while True:
            rrd = write_rrd(rec, stem.with_suffix(".rrd"), gaussians_every=rrd_every)
            if rrd.stat().st_size <= limit or rrd_every >= rec.num_steps:
                break
            rrd_every *= 2
    except GaudpError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    m = rec.meta["recon"]["metrics"]
    print(f"[sample] {npz} ({npz.stat().st_size / 1e6:.1f} MB, fields every {every} steps)")
    print(f"[sample] {rrd} ({rrd.stat().st_size / 1e6:.1f} MB, 1 in {rrd_every} fields logged)")
    for name, row in m.items():
        lp = "n/a" if row["lpips"] is None else f"{row['lpips']:.3f}"
        print(
            f"[sample] {name}: PSNR {row['psnr']:.2f} (ref {row['psnr_ref']:.2f}, novel {row.get('psnr_novel', float('nan')):.2f}) "
            f"SSIM {row['ssim']:.3f} LPIPS {lp}"
        )
    if not rec.meta["recon"]["lpips"]["available"]:
        print(f"[sample] LPIPS unavailable: {rec.meta['recon']['lpips']['reason']}")
    print(f"[sample] done in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
