"""One-line CLI errors: name the input and what was expected, then exit non-zero.

The library names an input by its field (`GaudpError.field`, e.g. "seed_start"); this is the one place
that turns a field into the flag a user typed. Flags are the field's name in kebab case unless listed
in FLAG_FOR_FIELD.
"""

from __future__ import annotations

import typer

from gaudp.errors import GaudpError

# fields whose flag is not `--` + the field in kebab case
FLAG_FOR_FIELD: dict[str, str] = {
    "preset_name": "--preset",
    "kind": "--policy",
    "path": "PATH",
    "root": "DIR",
}


def flag_for(field: str) -> str:
    return FLAG_FOR_FIELD.get(field, "--" + field.replace("_", "-"))


def error_line(e: GaudpError) -> str:
    """The message `main` prints for a library error: the field shown as its flag."""
    return f"{flag_for(e.field)}: {e.detail}" if e.field else e.detail


def fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)
