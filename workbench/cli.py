"""`gaudp-workbench`: a thin typer layer over the library.

Commands live in workbench/commands/<area>.py as plain functions (a group as a `typer.Typer`); COMMANDS and
GROUPS below are the one list of them, in the order `--help` shows. Importing a command module is cheap:
each imports the library it drives inside the command. Library errors (GaudpError) and usage errors (a bad
flag, choice, type or range) become one-line `error:` messages naming the flag (a training stopped by Ctrl-C
prints its `stopped:` line the same way).
"""

from __future__ import annotations

import sys

import typer
from typer.core import TyperGroup

from gaudp.errors import GaudpError
from workbench.commands import compare, data, evaluate, experiments, export, recon, serve, sim, train
from workbench.errors import error_line


class OneLineErrors(TyperGroup):
    """Every command's library errors (GaudpError, after its label: "error", a stopped training's "stopped")
    and I/O errors become one line and a non-zero exit, here in one place, so commands never catch them and an
    in-process invocation behaves as the shell one."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except GaudpError as e:  # a stopped training prints "stopped:" and exits 130, a bad input 2
            typer.echo(f"{e.label}: {error_line(e)}", err=True)
            raise typer.Exit(e.exit_code) from None
        except OSError as e:  # disk full, permissions, a vanished file: the writers left earlier data intact
            where = f" ({e.filename})" if getattr(e, "filename", None) else ""
            typer.echo(f"error: {e.strerror or e}{where}", err=True)
            raise typer.Exit(1) from None


app = typer.Typer(
    cls=OneLineErrors,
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


COMMANDS = (
    ("tasks", sim.tasks),
    ("render", sim.render),
    ("collect", data.collect),
    ("train", train.train_cmd),
    ("variants", train.variants_cmd),
    ("params", train.params_cmd),
    ("eval", evaluate.eval_cmd),
    ("open-loop", evaluate.open_loop_cmd),
    ("reliance", evaluate.reliance_cmd),
    ("results", evaluate.results_cmd),
    ("cell", evaluate.cell_cmd),
    ("compare", compare.compare_cmd),
    ("reproduce", experiments.reproduce_cmd),
    ("export", export.export_cmd),
    ("serve", serve.serve_cmd),
    ("record", serve.record_cmd),
)
GROUPS = (
    ("dataset", data.dataset_app),
    ("train-recon", recon.app),
)

for _name, _fn in COMMANDS:
    app.command(_name)(_fn)
for _name, _group in GROUPS:
    app.add_typer(_group, name=_name)


def main() -> None:
    try:
        code = app(standalone_mode=False)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(1)
    except typer.TyperException as e:  # a usage error (bad flag, choice, type, range): one line naming it
        message = (e.format_message() if hasattr(e, "format_message") else str(e)).replace(
            "Value error, ", ""
        )
        if message:  # empty when a group without arguments has just printed its help
            ctx = getattr(e, "ctx", None)
            hint = f" (`{ctx.command_path} --help` lists the options)" if ctx is not None else ""
            typer.echo(f"error: {message}{hint}", err=True)
        sys.exit(getattr(e, "exit_code", 2))
    if isinstance(code, int) and code:
        sys.exit(code)


if __name__ == "__main__":
    main()
