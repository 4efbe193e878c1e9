"""`make demo`: serve the workbench on the bundled default, with no training step.

The default is the newest shipped sample record in recordings/ (a real expert rollout with its
Gaussians); when shipped policy checkpoints exist the app can also run new rollouts from the page.
Override with GAUDP_DEMO_ARGS, e.g. GAUDP_DEMO_ARGS="--task TwoRobotsStackCube-rf".
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def default_args() -> list[str]:
    samples = sorted((ROOT / "recordings").glob("sample_*.npz"))
    if not samples:
        return ["--task", "LiftBarrier-rf"]
    args = ["--record", str(samples[-1].relative_to(Path.cwd()) if samples[-1].is_relative_to(Path.cwd())
                             else samples[-1])]
    return args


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
