"""`rewardlang train / eval / finetune`: typer commands over `rcrl_backend.api`.

This is the only place where the backend's typed errors become exit codes and where process-wide
state is touched: the Ctrl-C handler (the first Ctrl-C stops the run after a checkpoint, a second
one at once) and JAX's persistent compilation cache. Imports nothing heavy at module level (JAX and
the envs load inside the command bodies), so that `rewardlang check` starts fast. Exit codes: 0 ok,
1 spec error, 2 usage error, 3 training diverged, 130 interrupted by Ctrl-C (after a checkpoint).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path
from typing import Optional

import typer

EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 2, 3, 130


def _command(body) -> int:
    """Run a command body; map the backend's errors to their exit codes (spec errors go up)."""
    from rcrl_backend.errors import Diverged, Interrupted, UsageError

    try:
        body()
    except UsageError as err:
        typer.echo(f"error: {err}", err=True)
        return EXIT_USAGE
    except Diverged as err:
        typer.echo(f"error: {err}", err=True)
        return EXIT_DIVERGED
    except Interrupted as err:
        typer.echo(str(err), err=True)
        return EXIT_INTERRUPTED
    return 0


@contextlib.contextmanager
def _stop_on_ctrl_c():
    """An event the first Ctrl-C sets (the loop then saves and stops); a second one stops at once."""
    stop = threading.Event()

    def handler(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    if threading.current_thread() is not threading.main_thread():  # signals reach the main thread only
        yield stop
        return
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def use_compilation_cache() -> None:
    """Reuse compiled updates across runs and resumes (the first compile takes ~15 s on CPU)."""
    import os

    import jax

    if jax.config.jax_compilation_cache_dir is None:
        path = os.environ.get("REWARDLANG_JAX_CACHE") or str(Path.home() / ".cache" / "rewardlang" / "jax")
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # eager init compiles ~100 tiny ops


def _done(run) -> None:
    s = run.state
    typer.echo(f"done: {s['env_steps']} env steps, {s['updates']} updates, last eval return "
               f"{s['last_eval']:.1f}; run directory {run.path}", err=True)


def register(app: typer.Typer, run, existing) -> None:
    """Add the backend's commands; `run` maps spec errors (exit 1) and its own usage errors."""

    @app.command()
    def train(
        spec: Path = typer.Argument(..., help="A .rew file or a compiled artifact directory."),
        family: Optional[str] = typer.Option(None, "--family", help="Family to condition on (RCRL); none = baseline."),
        agent: Optional[str] = typer.Option(None, "--agent", help="The backbone: simbav2 (default) | brc."),
        tasks: Optional[str] = typer.Option(None, "--tasks", help="Multi-task (brc): one env per member of this finite family, each acting under its own; with --family of the same family, ARC."),
        alpha: Optional[float] = typer.Option(None, "--alpha", min=0.0, max=1.0, help="Nominal fraction of each update batch."),
        steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Total env steps."),
        seed: Optional[int] = typer.Option(None, "--seed"),
        seeds: Optional[str] = typer.Option(None, "--seeds", help="Train one run per seed in this process (e.g. 0,1,2,3 or 0-3), in OUT/s<seed> (default runs/<spec>-<family>/s<seed>); with --resume, continue them all."),
        preset: Optional[str] = typer.Option(None, "--preset", help="A preset of the agent (simbav2: simbav2 | cpu-small | simbav2-rcrl-split; brc: brc | brc-cpu); default its first."),
        config: Optional[Path] = typer.Option(None, "--config", help="JSON/YAML file of config overrides."),
        out: Optional[Path] = typer.Option(None, "--out", help="Run directory (default runs/<spec>-<family>-s<seed>); with --seeds, the directory of the runs s<seed>/ (default runs/<spec>-<family>)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out (default runs/<spec>-<family>-s<seed>) from its last checkpoint."),
        force: bool = typer.Option(False, "--force", help="Start over in an existing run directory."),
        no_condition: bool = typer.Option(False, "--no-condition", help="Relabel without conditioning (ablation)."),
        explore_family: bool = typer.Option(False, "--explore-family", help="Act under a member drawn per episode."),
        num_envs: Optional[int] = typer.Option(None, "--num-envs", min=1),
        eval_every: Optional[int] = typer.Option(None, "--eval-every", min=1, help="Env steps between evaluations."),
        eval_episodes: Optional[int] = typer.Option(None, "--eval-episodes", min=1),
        checkpoint_every: Optional[int] = typer.Option(None, "--checkpoint-every", min=1, help="Env steps between checkpoints."),
    ) -> None:
        """Train a (reward-conditioned) agent on a spec's env and nominal reward."""

        def body():
            from rcrl_backend import api
            from rcrl_backend import seeds as seed_group

            seed_list = seed_group.parse(seeds) if seeds is not None else None
            use_compilation_cache()
            with _stop_on_ctrl_c() as stop:
                result = api.train(existing(spec), family=family, agent=agent, preset=preset, steps=steps,
                                   seed=seed, out=out, config=config and existing(config), resume=resume,
                                   force=force, stop=stop, num_envs=num_envs, eval_every=eval_every,
                                   eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                                   explore_family=explore_family or None, alpha=alpha, tasks=tasks,
                                   no_condition=no_condition or None, seeds=seed_list)
            for each in result if isinstance(result, list) else [result]:
                _done(each)

        run(lambda: _command(body))

    @app.command("eval")
    def eval_(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        family: Optional[str] = typer.Option(None, "--family", help="Finite family to sweep (default: the run's)."),
        episodes: int = typer.Option(10, "--episodes", min=1, help="Deterministic episodes per member."),
        members: int = typer.Option(33, "--members", min=1, help="Sweep at most this many evenly spaced members."),
        out: Optional[Path] = typer.Option(None, "--out", help="Directory for the table and plot (default RUN/eval)."),
    ) -> None:
        """Zero-shot steering sweep: return of every family member under its own conditioning."""

        def body():
            from rcrl_backend import api

            use_compilation_cache()
            doc = api.Run(existing(run_dir)).evaluate(family, episodes=episodes, members=members, out=out)
            _print_sweep(doc)

        run(lambda: _command(body))

    @app.command()
    def finetune(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        reward: str = typer.Option(..., "--reward", help="The target reward, e.g. 'stand_at(h=0.5)'."),
        steps: int = typer.Option(..., "--steps", min=1, help="Env steps of finetuning."),
        out: Optional[Path] = typer.Option(None, "--out", help="New run directory (default RUN-ft-<reward>)."),
        seed: Optional[int] = typer.Option(None, "--seed"),
        force: bool = typer.Option(False, "--force", help="Start over in an existing output directory."),
    ) -> None:
        """Load actor and critic, re-init the optimizer, condition on the target reward and train on it."""

        def body():
            from rcrl_backend import api

            use_compilation_cache()
            with _stop_on_ctrl_c() as stop:
                result = api.Run(existing(run_dir)).finetune(reward, steps, out=out, seed=seed, force=force,
                                                             stop=stop)
            _done(result)

        run(lambda: _command(body))


def _print_sweep(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    view = Table(title=f"{doc['run']}: family '{doc['family']}', conditioning on "
                       f"{'each member' if doc['conditioning'] == 'member' else 'the nominal'}, "
                       f"{doc['episodes']} episodes each")
    for col in ("#", "member", "return", "std", "length"):
        view.add_column(col, justify="right" if col != "member" else "left")
    for e in doc["members"]:
        view.add_row(str(e["member"]), e["label"], f"{e['return']:.1f}", f"{e['return_std']:.1f}", f"{e['length']:.0f}")
    console = Console()
    console.print(view)
    console.print(f"wrote {', '.join(doc['files'])}", markup=False, highlight=False)
