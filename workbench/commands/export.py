"""`gaudp-workbench export`: a compact copy of a trained policy or reconstructor (EMA weights, float16 or int8)."""

from __future__ import annotations

from pathlib import Path

import typer

from gaudp.choices import EXPORT_DTYPES, listed


def export_cmd(
    src: Path = typer.Argument(
        ..., help="policy run / checkpoint dir, or reconstructor run / checkpoint dir"
    ),
    out: Path = typer.Option(..., "--out", help="where the compact checkpoint directory goes"),
    dtype: str = typer.Option(
        "float16",
        "--dtype",
        help=f"how the large weight tensors are stored: {listed(EXPORT_DTYPES)}",
    ),
    recon: Path = typer.Option(
        None, "--recon", help="GauDP: its exported reconstructor, recorded relative to --out"
    ),
) -> None:
    """Write EMA weights + meta (no optimiser state) so a checkpoint can be shipped or shared."""
    from gaudp.errors import BadInputError
    from gaudp.export import artifact_kind, export_policy, export_recon

    if out.resolve() == src.resolve():
        raise BadInputError("--out: must differ from the source checkpoint")
    kind = artifact_kind(src)
    if kind == "policy":
        path = export_policy(src, out, dtype=dtype, recon=recon)
    else:
        if recon is not None:
            raise BadInputError("--recon: only for exporting a GauDP policy")
        path = export_recon(src, out, dtype=dtype)
    size = sum(f.stat().st_size for f in path.iterdir()) / 1e6
    typer.echo(f"exported {kind} checkpoint to {path} ({size:.1f} MB, {dtype})")
