"""The `rewardlang` command line: one typer app, each command a thin shell over a library call.

Exit codes: 0 ok, 1 spec error (diagnostics printed with carets), 2 usage error. Library code raises
`SpecError`; only this module turns it into output and an exit code, so no traceback reaches a user.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from rewardlang.diagnostics import SpecError, print_diagnostics

EXIT_OK, EXIT_SPEC_ERROR, EXIT_USAGE = 0, 1, 2

app = typer.Typer(
    name="rewardlang",
    help="Composite RL rewards: check, compile, validate against the env, train steerable agents.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _run(fn, *args, **kwargs) -> None:
    """Call a command body; map spec errors and usage errors to their exit codes."""
    try:
        code = fn(*args, **kwargs)
    except SpecError as err:
        print_diagnostics(err.diagnostics)
        raise typer.Exit(EXIT_SPEC_ERROR)
    except UsageError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(EXIT_USAGE)
    raise typer.Exit(code or EXIT_OK)


class UsageError(Exception):
    """A command was called wrongly (missing file, bad option value): exit code 2."""


def _existing(path: Path) -> Path:
    if not path.exists():
        raise UsageError(f"no such file or directory: {path}")
    return path


@app.command()
def check(
    spec: Path = typer.Argument(..., help="A .rew file."),
    json: bool = typer.Option(False, "--json", help="Machine-readable diagnostics on stdout."),
    ranges: bool = typer.Option(False, "--ranges", help="Print each term's and reward's proven range."),
) -> None:
    """Parse and statically check a spec; print diagnostics with carets."""
    from rewardlang.commands.check import run_check

    _run(lambda: run_check(_existing(spec), as_json=json, show_ranges=ranges))


@app.command("compile")
def compile_(
    spec: Path = typer.Argument(..., help="A .rew file."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", help="Directory for the artifact."),
    json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    seed: int = typer.Option(0, "--seed", help="Seed for finite families drawn once (size=N)."),
) -> None:
    """Compile a spec: canonical IR + hash + a summary of signals, stored layout, psi and families."""
    from rewardlang.commands.compile import run_compile

    _run(lambda: run_compile(_existing(spec), out=out, as_json=json, seed=seed))


@app.command()
def validate(
    spec: Path = typer.Argument(..., help="A .rew file."),
    steps: int = typer.Option(2000, "--steps", min=1, help="Env steps to roll."),
    seed: int = typer.Option(0, "--seed"),
    json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write a member-correlation heatmap PNG."),
) -> None:
    """Roll the env with random actions and check the spec against the env's own reward."""
    from rewardlang.commands.validate import run_validate

    _run(lambda: run_validate(_existing(spec), steps=steps, seed=seed, as_json=json, plot=plot))


# train / eval / finetune live in the backend; they are registered here, the only module above both.
from rcrl_backend.cli import register as _register_backend_commands  # noqa: E402

_register_backend_commands(app, _run, _existing)


def main() -> None:
    """Console-script entry point."""
    try:
        app(standalone_mode=True)
    except KeyboardInterrupt:
        sys.exit(130)
