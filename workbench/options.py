"""The options many commands share, defined once: flag name, type, choices and help.

Choices are `Literal`s built from the library's own lists (presets, policy kinds), so
typer lists them in --help and refuses anything else with an error that names the flag, and a new entry in
the library's list reaches every command. A command gives its own default in its signature:
`preset: Preset = "cpu"`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Literal

import typer

from gaudp.choices import TRUNK_DTYPE_CHOICES, listed
from gaudp.config import PRESET_NAMES
from gaudp.variants import POLICY_KINDS

PresetName = Literal[PRESET_NAMES]  # type: ignore[valid-type]
PolicyKind = Literal[POLICY_KINDS]  # type: ignore[valid-type]

_DEVICE = re.compile(r"^(auto|cpu|cuda(:\d+)?)$")
SEED_MAX = 2**32 - 1  # numpy's seed range; the simulator seeds episodes with it


def _check_device(value: str | None) -> str | None:
    if value is not None and not _DEVICE.match(value):
        raise typer.BadParameter(f"{value!r}: expected auto, cpu, cuda or cuda:N")
    return value


Preset = Annotated[
    PresetName, typer.Option("--preset", help="scale: tiny (tests) | cpu (this machine) | paper")
]
Device = Annotated[str, typer.Option("--device", help="auto | cpu | cuda | cuda:N", callback=_check_device)]
Threads = Annotated[int | None, typer.Option("--threads", min=1, help="torch CPU threads (default: torch's)")]
Seed = Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="random seed")]
Progress = Annotated[bool, typer.Option("--progress/--no-progress", help="progress bars")]
Task = Annotated[
    str, typer.Option("--task", help="task id, e.g. LiftBarrier-rf (`gaudp-workbench tasks` lists them)")
]
Policy = Annotated[PolicyKind, typer.Option("--policy", help="policy kind (`gaudp-workbench variants`)")]

Recon = Annotated[
    Path | None, typer.Option("--recon", help="GauDP reconstructor checkpoint (default: the one in the meta)")
]
ReconDtype = Annotated[
    str,
    typer.Option("--recon-dtype", help=f"GauDP reconstructor blocks: {listed(TRUNK_DTYPE_CHOICES)}"),
]
InferenceSteps = Annotated[
    int | None, typer.Option("--inference-steps", help="diffusion denoising steps override")
]
