"""One-line CLI errors: name the input and what was expected, then exit non-zero."""

from __future__ import annotations

import typer


def fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)
