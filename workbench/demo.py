"""`make demo`: serve the workbench on the bundled default, with no training step.

The default is the newest shipped sample record in recordings/ (a GauDP or expert rollout with its
Gaussians); when shipped policy checkpoints exist the app can also run new rollouts from the page.
Override with GAUDP_DEMO_ARGS, e.g. GAUDP_DEMO_ARGS="--task TwoRobotsStackCube-rf".
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


SHIPPED_POLICIES = (
    "gaudp_LiftBarrier-rf_cpu",
    "dp_LiftBarrier-rf_cpu",
)  # first found drives the rollout button


def _shown(p: Path) -> str:
    return str(p.relative_to(Path.cwd()) if p.is_relative_to(Path.cwd()) else p)


def default_args() -> list[str]:
    args: list[str] = []
    samples = sorted((ROOT / "recordings").glob("sample_*.npz"))
    if samples:
        args += ["--record", _shown(samples[-1])]
    for name in SHIPPED_POLICIES:
        ckpt = ROOT / "checkpoints" / name
        if (ckpt / "meta.json").is_file():
            args += ["--ckpt", _shown(ckpt), "--task", "LiftBarrier-rf"]
            break
    return args or ["--task", "LiftBarrier-rf"]


def main() -> None:
    from workbench.cli import main as cli_main

    extra = shlex.split(os.environ.get("GAUDP_DEMO_ARGS", ""))
    args = extra or default_args()
    port = os.environ.get("GAUDP_DEMO_PORT", "8080")
    sys.argv = ["gaudp-workbench", "serve", *args, "--host", "127.0.0.1", "--port", port]
    print(f"[demo] gaudp-workbench {' '.join(sys.argv[1:])}", flush=True)
    cli_main()


if __name__ == "__main__":
    main()
