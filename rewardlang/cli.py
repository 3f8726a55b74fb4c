"""The `rewardlang` command line: one typer app, each command a thin shell over a library call.

Exit codes are `rewardlang.errors`'s. Library code raises `SpecError` and `UsageError`; only this
module (and the commands it registers) turns them into output and an exit code, so no traceback
reaches a user. Commands of other packages (the trainer's `train`, `eval`, ...) register through
the `rewardlang.commands` entry point group: this module never imports them by name.
"""

from __future__ import annotations

import json as json_module
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from rewardlang.diagnostics import SpecError, print_diagnostics
from rewardlang.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_SPEC_ERROR, EXIT_USAGE, UsageError

app = typer.Typer(
    name="rewardlang",
    help="Composite RL rewards: check, compile, validate against the env, train steerable agents.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


MAX_STEPS = 10_000_000
MAX_SEED = 2**32 - 1  # what NumPy, gymnasium and dm_control accept as a seed


def use_jax_cache() -> None:
    """JAX's persistent compilation cache in `jax/` of the cache directory (`rewardlang.cache`; or
    `$REWARDLANG_JAX_CACHE`), unless the process chose one already or caching is off: a command's
    compiled programs, down to the tiny ones a family's draw runs, are reused by the next one."""
    import jax

    from rewardlang import cache

    root = cache.directory()
    path = os.environ.get("REWARDLANG_JAX_CACHE") or (root and str(root / "jax"))
    if jax.config.jax_compilation_cache_dir is None and path:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _run(fn, *args, **kwargs) -> None:
    """Call a command body; map spec errors and usage errors to their exit codes."""
    try:
        code = fn(*args, **kwargs)
    except SpecError as err:
        print_diagnostics(err.diagnostics, err.source)
        raise typer.Exit(EXIT_SPEC_ERROR)
    except UsageError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(EXIT_USAGE)
    except OSError as err:  # a file the command reads or writes: the path is the caller's
        where = f"{err.filename}: " if err.filename else ""
        typer.echo(f"error: {where}{err.strerror or err}", err=True)
        raise typer.Exit(EXIT_USAGE)
    except RuntimeError as err:
        if not str(err).startswith("Unable to initialize backend"):  # JAX: a platform JAX_PLATFORMS names
            raise
        typer.echo(f"error: {str(err).splitlines()[0]} (JAX_PLATFORMS={os.environ.get('JAX_PLATFORMS', '')!r})",
                   err=True)
        raise typer.Exit(EXIT_USAGE)
    raise typer.Exit(code or EXIT_OK)


def _existing(path: Path) -> Path:
    if not path.exists():
        raise UsageError(f"no such file or directory: {path}")
    return path


def _spec_file(path: Path) -> Path:
    """A spec argument: an existing file (not a directory)."""
    if str(path) == ".":
        raise UsageError("no spec file given (the path is empty or '.')")
    if _existing(path).is_dir():
        raise UsageError(f"{path} is a directory; expected a .rew file")
    return path


def _output_file(path: Path, option: str) -> Path:
    """A file the command will write: not a directory, below a directory it can create."""
    if path.is_dir():
        raise UsageError(f"{option} {path} is a directory; expected a file name")
    _creatable(path.parent, option, path)
    return path


def _output_dir(path: Path, option: str) -> Path:
    """A directory the command will create or fill."""
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path} is a file; expected a directory")
    _creatable(path, option, path)
    return path


def _creatable(path: Path, option: str, given: Path) -> None:
    """The nearest existing ancestor of `path` is a writable directory."""
    existing = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    if not existing.is_dir():
        raise UsageError(f"{option} {given}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {given}: {existing} is not writable")


def _json_usage(fn):
    """`fn` with usage errors reported as JSON on stdout (`check --json` always prints JSON)."""
    def run():
        try:
            return fn()
        except (UsageError, OSError) as err:
            message = str(err) if isinstance(err, UsageError) else f"{err.filename}: {err.strerror}"
            typer.echo(json_module.dumps({"ok": False, "error": message, "diagnostics": []}, indent=2))
            return EXIT_USAGE
    return run


@app.command()
def check(
    spec: Optional[Path] = typer.Argument(None, help="A .rew file.", show_default=False),
    json: bool = typer.Option(False, "--json", help="Machine-readable diagnostics on stdout."),
    ranges: bool = typer.Option(False, "--ranges", help="Print each term's and reward's proven range."),
) -> None:
    """Parse and statically check a spec; print diagnostics with carets."""
    from rewardlang.commands.check import run_check

    body = lambda: run_check(_spec_file(spec or Path("")), as_json=json, show_ranges=ranges)  # noqa: E731
    _run(_json_usage(body) if json else body)


@app.command("compile")
def compile_(
    spec: Path = typer.Argument(..., help="A .rew file."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", help="Directory for the artifact."),
    json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    seed: int = typer.Option(0, "--seed", min=0, max=MAX_SEED,
                             help="Seed for finite families drawn once (size=N)."),
) -> None:
    """Compile a spec: canonical IR + hash + a summary of signals, stored layout, psi and families."""
    from rewardlang.commands.compile import run_compile

    use_jax_cache()
    _run(lambda: run_compile(_spec_file(spec), out=out and _output_dir(out, "--out"), as_json=json,
                             seed=seed))


@app.command()
def validate(
    spec: Path = typer.Argument(..., help="A .rew file."),
    steps: int = typer.Option(2000, "--steps", min=1, max=MAX_STEPS, help="Env steps to roll."),
    seed: int = typer.Option(0, "--seed", min=0, max=MAX_SEED),
    json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write a member-correlation heatmap PNG."),
    states: str = typer.Option("rollout", "--states", help="rollout: random actions; random: random physics states of a MuJoCo env (dm_control, gymnasium MuJoCo), joints over their ranges or near upright, where a sparse reward is non-zero."),
) -> None:
    """Roll the env with random actions (or set random states) and check the spec against the env's own reward."""
    from rewardlang.commands.validate import run_validate

    use_jax_cache()
    _run(lambda: run_validate(_spec_file(spec), steps=steps, seed=seed, as_json=json,
                              plot=plot and _output_file(plot, "--plot"), states=states))


@app.command()
def explain(
    code: Optional[str] = typer.Argument(None, help="A diagnostic code, e.g. E504; none lists them all.",
                                         show_default=False),
) -> None:
    """Print a diagnostic code's long explanation, with an example (as docs/errors.md does)."""
    from rewardlang.codes import CODES, explain as explained

    def body():
        if code is None:
            width = max(len(c) for c in CODES)
            typer.echo("\n".join(f"{c.code:<{width}}  {c.title}" for c in CODES.values()))
            return
        if code.upper() not in CODES:
            from rewardlang.diagnostics import did_you_mean

            hint = did_you_mean(code.upper(), CODES) or "`rewardlang explain` lists them all"
            raise UsageError(f"no diagnostic code {code}; {hint}")
        typer.echo(explained(code), nl=False)

    _run(body)


def _register_commands() -> None:
    """Add the commands other installed packages declare (entry points in the group
    `rewardlang.commands`: `register(app, run, existing)`), each once."""
    from importlib.metadata import entry_points

    for _, point in sorted({ep.value: ep for ep in entry_points(group="rewardlang.commands")}.items()):
        point.load()(app, _run, _existing)


_register_commands()


def _jax_environment_error() -> str | None:
    """What JAX cannot read in the JAX_* environment variables (it reads them on import), if any."""
    if not any(name.startswith("JAX_") for name in os.environ):
        return None  # nothing to read: JAX stays unloaded until a command needs it
    try:
        import jax  # noqa: F401
    except ValueError as err:
        return str(err)
    return None


# What MuJoCo and dm_control accept as MUJOCO_GL (both refuse anything else on import).
GL_BACKENDS = ("egl", "osmesa", "glfw")
GL_VALUES = (*GL_BACKENDS, "", "0", "1", "disable", "disabled", "enable", "enabled", "false", "off", "on", "true")
STATIC = ("check", "compile")  # commands that never render


def _gl_environment_error(argv: list[str]) -> str | None:
    """What is wrong with MUJOCO_GL, for a command that may render; a static command runs with
    rendering disabled instead (it needs no OpenGL at all)."""
    value = os.environ.get("MUJOCO_GL")
    if value is None or value in GL_VALUES:
        return None
    if argv and argv[0] in STATIC:
        os.environ["MUJOCO_GL"] = "disable"
        return None
    return (f"MUJOCO_GL={value!r} is not an OpenGL backend MuJoCo knows ({', '.join(GL_BACKENDS)}, or "
            f"'disable'); unset it to let rewardlang choose, or set one of them")


def main() -> None:
    """Console-script entry point."""
    jax_error = None if sys.argv[1:2] in (["check"], ["explain"]) else _jax_environment_error()  # those need no JAX
    bad_environment = f"{jax_error} (set in the environment)" if jax_error else _gl_environment_error(sys.argv[1:])
    if bad_environment:
        typer.echo(f"error: {bad_environment}", err=True)
        sys.exit(EXIT_USAGE)
    try:
        if not _wants_json(sys.argv[1:]):
            app(standalone_mode=True)  # typer prints usage errors (exit 2) itself
            return
        code = app(standalone_mode=False)
    except KeyboardInterrupt:
        sys.exit(EXIT_INTERRUPTED)
    except Exception as exc:
        if not _is_usage_error(exc):
            raise
        print(json_module.dumps({"ok": False, "error": exc.format_message(), "diagnostics": []}, indent=2))
        sys.exit(exc.exit_code)
    sys.exit(code if isinstance(code, int) else EXIT_OK)


def _wants_json(argv: list[str]) -> bool:
    """`check ... --json`: the caller parses stdout, so even a bad option is answered in JSON."""
    return bool(argv) and argv[0] == "check" and "--json" in argv


def _is_usage_error(exc: Exception) -> bool:
    """click's usage errors (a bad option or argument), whichever click typer runs on."""
    return callable(getattr(exc, "format_message", None)) and isinstance(getattr(exc, "exit_code", None), int)
