"""`gaudp-workbench`: a thin typer layer over the library. Each command group lives in
workbench/commands/<name>.py and exposes `register(app)`; they are discovered here so that rooms
can add commands without touching this file. Library errors (GaudpError) and usage errors (a bad flag,
choice, type or range) become one-line `error:` messages.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

from gaudp.errors import GaudpError

app = typer.Typer(
    name="gaudp-workbench",
    help="GauDP: Gaussian-image synergy in diffusion policies for multi-arm collaboration.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def _root() -> None:
    """GauDP Workbench: tasks, experts, reconstruction, policies, evaluation and the viewer."""


@app.command("version")
def version() -> None:
    """Print the package versions this install runs on (also recorded in every artefact)."""
    from gaudp.io import package_versions

    for name, v in package_versions().items():
        typer.echo(f"{name} {v}")


def _register_commands() -> None:
    import workbench.commands as pkg

    for mod in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"workbench.commands.{mod.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(app)


_register_commands()


def main() -> None:
    try:
        code = app(standalone_mode=False)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(1)
    except typer.TyperException as e:  # a usage error (bad flag, choice, type, range): one line naming it
        message = (e.format_message() if hasattr(e, "format_message") else str(e)).replace("Value error, ", "")
        if message:  # empty when a group without arguments has just printed its help
            ctx = getattr(e, "ctx", None)
            hint = f" (`{ctx.command_path} --help` lists the options)" if ctx is not None else ""
            typer.echo(f"error: {message}{hint}", err=True)
        sys.exit(getattr(e, "exit_code", 2))
    except GaudpError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except OSError as e:  # disk full, permissions, a vanished file: the writers left earlier data intact
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        typer.echo(f"error: {e.strerror or e}{where}", err=True)
        sys.exit(1)
    if isinstance(code, int) and code:
        sys.exit(code)


if __name__ == "__main__":
    main()
