"""`rewardlang train / eval / finetune / sweep`: typer commands over `rcrl_backend.api` and `.sweep`.

This is the only place where the backend's typed errors become exit codes and where process-wide
state is touched: the Ctrl-C handler (the first Ctrl-C stops the run after a checkpoint, a second
one at once) and JAX's persistent compilation cache. Imports nothing heavy at module level (JAX and
the envs load inside the command bodies), so that `rewardlang check` starts fast. The exit codes
are `rewardlang.errors`'s (for `sweep`, 1: a trial failed). `register` is this package's entry point
in the group `rewardlang.commands`, which `rewardlang`'s command line reads without importing the
backend. In a sweep the Ray workers run each trial as `train` does.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path
from typing import Optional

import typer

from rewardlang.errors import EXIT_DIVERGED, EXIT_INTERRUPTED, EXIT_SPEC_ERROR, EXIT_USAGE


def _command(body) -> int:
    """Run a command body; map the backend's errors to their exit codes (spec errors go up) and
    print its warnings as `warning: ...` lines."""
    import warnings

    from rcrl_backend.errors import DamagedCheckpoint, Diverged, Interrupted, UsageError

    def show(message, category, *args, **kwargs):
        typer.echo(f"warning: {message}", err=True)

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", DamagedCheckpoint)
            warnings.showwarning = show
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


def configure_jax() -> None:
    """JAX as the command line runs it: one CPU device per core, and compiled updates reused across
    runs and resumes (the first compile takes ~15 s on CPU).

    XLA runs a program on one CPU device as a sequence of operations, each spread over the cores as
    well as it goes; the pixel encoder's row copies and narrow matrix products spread poorly. Split
    over one device per core, each running its share of the batch as a program of its own, they run
    side by side (`rcrl_backend.agents.drqv2.conv`). Work written for one device runs on the first, as before.
    The count can only be set before JAX starts, and is left alone when chosen already
    (`JAX_NUM_CPU_DEVICES`, `--xla_force_host_platform_device_count` in `XLA_FLAGS`).
    """
    import os

    import jax

    from rcrl_backend.devices import cores

    chosen = jax.config.jax_num_cpu_devices >= 0 or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
    if not chosen:
        with contextlib.suppress(RuntimeError):  # JAX has started: its devices stay as they are
            jax.config.update("jax_num_cpu_devices", cores())
    from rewardlang.cli import use_jax_cache

    use_jax_cache()  # eager init compiles ~100 tiny programs


WANDB_HELP = "Also log to this W&B project (the wandb extra; WANDB_MODE=offline logs locally); a resume continues the same W&B run."
MLFLOW_HELP = "Also log to MLflow at this tracking URI (the mlflow extra, MLflow's client), e.g. a tracking server http://host:5000, or file:./mlruns with MLFLOW_ALLOW_FILE_STORE=true; a resume continues the same MLflow run."
EARLY_STOP_HELP = "Stop once N evaluations in a row have not raised the best mean eval return (a checkpoint is saved; --resume continues)."


def _callbacks(wandb: str | None, mlflow: str | None, early_stop: int | None) -> list:
    from rcrl_backend.callbacks import EarlyStopping
    from rcrl_backend.loggers import MLflow, WandB

    return ([WandB(wandb)] if wandb else []) + ([MLflow(mlflow)] if mlflow else []) + \
        ([EarlyStopping(early_stop)] if early_stop else [])


def _done(run) -> None:
    s = run.state
    early = f" (stopped early; --steps is {run.config.steps})" if s["env_steps"] < run.config.steps else ""
    typer.echo(f"done: {s['env_steps']} env steps{early}, {s['updates']} updates, last eval return "
               f"{s['last_eval']:.1f}; run directory {run.path}", err=True)


def register(app: typer.Typer, run, existing) -> None:
    """Add the backend's commands; `run` maps spec errors (exit 1) and its own usage errors."""

    @app.command()
    def report(
        runs: list[Path] = typer.Argument(..., help="Run directories written by `rewardlang train` (e.g. runs/*)."),
        out: Path = typer.Option(..., "-o", "--out", help="Directory for report.md, report.json and the figures."),
        signal: Optional[str] = typer.Option(None, "--signal", help="The behaviour on the steering plots' y axis (a scalar signal; default: the one the family's parameter shares units with, else the one most rank-correlated with it)."),
        reps: int = typer.Option(2000, "--reps", min=100, help="Bootstrap resamples for every interval."),
        seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap."),
    ) -> None:
        """Normalized scores, IQM/mean/median/optimality gap with bootstrap intervals, learning curves and steering plots."""

        def body():
            from rcrl_backend.report import build

            doc = build(runs, out, signal=signal, reps=reps, seed=seed)
            for note in doc["notes"]:
                typer.echo(f"note: {note}", err=True)
            typer.echo(f"{len(doc['runs'])} runs, {len(doc['tasks'])} tasks, {len(doc['variants'])} variants, "
                       f"{len(doc['steering'])} steering plots; wrote {out / 'report.md'}")

        run(lambda: _command(body))

    @app.command()
    def train(
        spec: Path = typer.Argument(..., help="A .rew file or a compiled artifact directory."),
        family: Optional[str] = typer.Option(None, "--family", help="Family to condition on (RCRL); none = baseline."),
        agent: Optional[str] = typer.Option(None, "--agent", help="The backbone, one registered in rcrl_backend/agents/ (simbav2, the default; brc; drqv2; sac); an unknown name lists them all."),
        tasks: Optional[str] = typer.Option(None, "--tasks", help="Multi-task (brc): one env per member of this finite family, each acting under its own; with --family of the same family, ARC."),
        alpha: Optional[float] = typer.Option(None, "--alpha", min=0.0, max=1.0, help="Nominal fraction of each update batch."),
        steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Total env steps."),
        seed: Optional[int] = typer.Option(None, "--seed"),
        seeds: Optional[str] = typer.Option(None, "--seeds", help="Train one run per seed in this process (e.g. 0,1,2,3 or 0-3), in OUT/s<seed> (default runs/<spec>-<family>/s<seed>); with --resume, continue them all."),
        preset: Optional[str] = typer.Option(None, "--preset", help="A preset of the agent, default its first (README.md lists them; an unknown name lists the agent's)."),
        config: Optional[Path] = typer.Option(None, "--config", help="JSON/YAML file of config overrides."),
        out: Optional[Path] = typer.Option(None, "--out", help="Run directory (default runs/<spec>-<family>-s<seed>); with --seeds, the directory of the runs s<seed>/ (default runs/<spec>-<family>)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out (default runs/<spec>-<family>-s<seed>) from its last checkpoint."),
        force: bool = typer.Option(False, "--force", help="Start over in an existing run directory."),
        no_condition: bool = typer.Option(False, "--no-condition", help="Relabel without conditioning (ablation)."),
        explore_family: bool = typer.Option(False, "--explore-family", help="Act under a member drawn per episode."),
        obs: Optional[str] = typer.Option(None, "--obs", help="What the agent sees: state (default) | pixels (dm_control: 84x84 RGB, 3 frames stacked; needs EGL or OSMesa)."),
        num_envs: Optional[int] = typer.Option(None, "--num-envs", min=1),
        eval_every: Optional[int] = typer.Option(None, "--eval-every", min=1, help="Env steps between evaluations."),
        eval_episodes: Optional[int] = typer.Option(None, "--eval-episodes", min=1),
        checkpoint_every: Optional[int] = typer.Option(None, "--checkpoint-every", min=1, help="Env steps between checkpoints."),
        wandb: Optional[str] = typer.Option(None, "--wandb", metavar="PROJECT", help=WANDB_HELP),
        mlflow: Optional[str] = typer.Option(None, "--mlflow", metavar="URI", help=MLFLOW_HELP),
        early_stop: Optional[int] = typer.Option(None, "--early-stop", min=1, metavar="N", help=EARLY_STOP_HELP),
    ) -> None:
        """Train a (reward-conditioned) agent on a spec's env and nominal reward."""

        def body():
            from rcrl_backend import api
            from rcrl_backend import seeds as seed_group

            seed_list = seed_group.parse(seeds) if seeds is not None else None
            hooks = _callbacks(wandb, mlflow, early_stop)
            configure_jax()
            with _stop_on_ctrl_c() as stop:
                result = api.train(existing(spec), family=family, agent=agent, preset=preset, steps=steps,
                                   seed=seed, out=out, config=config and existing(config), resume=resume,
                                   force=force, stop=stop, num_envs=num_envs, eval_every=eval_every,
                                   eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                                   explore_family=explore_family or None, alpha=alpha, tasks=tasks,
                                   no_condition=no_condition or None, obs=obs, seeds=seed_list, callbacks=hooks)
            for each in result:
                _done(each)

        run(lambda: _command(body))

    @app.command("eval")
    def eval_(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        family: Optional[str] = typer.Option(None, "--family", help="Family to sweep, finite or continuous (default: the run's)."),
        episodes: int = typer.Option(10, "--episodes", min=1, help="Deterministic episodes per member."),
        members: int = typer.Option(33, "--members", min=1, help="A finite family: at most this many evenly spaced members; a continuous one: this many members drawn from it (the same draws for every run), sorted along its parameter when it has one."),
        out: Optional[Path] = typer.Option(None, "--out", help="Directory for the table and plot (default RUN/eval)."),
        nominal: bool = typer.Option(False, "--nominal", help="The nominal return's mean and spread over --episodes episodes instead (what a run without a family gets)."),
        video: Optional[Path] = typer.Option(None, "--video", help="Also write one clip per member the sweep steered to into this directory (.mp4; the video extra)."),
    ) -> None:
        """Zero-shot steering sweep: every family member's return, each member acting under its own conditioning on the family the run was conditioned on, else one set of rollouts under the nominal judged with every member's reward. A run without a family, or --nominal: the nominal return over N episodes."""

        def body():
            from rcrl_backend import api

            from rcrl_backend.run import outside_source

            if video is not None:  # before the evaluation writes anything
                outside_source(existing(run_dir), video, "video directory", "--video")
            configure_jax()
            doc = api.Run(existing(run_dir)).evaluate(family, episodes=episodes, members=members, out=out,
                                                      nominal=nominal)
            if "members" in doc:
                _print_sweep(doc)
            else:
                _print_nominal(doc)
            if video is not None:
                from rcrl_backend.video import clips

                for clip in clips(existing(run_dir), doc, video):
                    typer.echo(f"wrote {clip['file']} ({clip['frames']} frames)")

        run(lambda: _command(body))

    @app.command()
    def export(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        out: Path = typer.Option(..., "-o", "--out", help="The file to write (.npz; --format onnx: .onnx)."),
        fmt: str = typer.Option("npz", "--format", help="npz: the policy for `rcrl_backend.load_policy` (actor, normalizer, conditioning, spec); onnx: the actor as an ONNX graph (the onnx extra)."),
    ) -> None:
        """Write the run's policy, actor only, for deployment: `rcrl_backend.load_policy(FILE)` acts with it."""

        def body():
            from rcrl_backend import deploy
            from rcrl_backend.errors import UsageError
            from rcrl_backend.run import outside_source

            configure_jax()
            if fmt not in ("npz", "onnx"):
                raise UsageError(f"--format takes npz or onnx; got {fmt!r}")
            source = existing(run_dir)
            if source.is_dir():
                outside_source(source, out, "export", "-o")
            policy = deploy.load_policy(source)
            written = policy.export(out) if fmt == "npz" else deploy.export_onnx(policy, out)
            typer.echo(f"wrote {written} ({written.stat().st_size:,} bytes; the run's step {policy.meta['env_steps']}, "
                       f"{policy.meta['checkpoint']})")

        run(lambda: _command(body))

    @app.command()
    def play(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        reward: list[str] = typer.Option([], "--reward", help="A reward to steer to, once per panel: a row label of the run's family, an instance such as 'run_at(v=3)', or 'nominal'; none: the nominal alone."),
        out: Path = typer.Option(..., "-o", "--out", help="The video to write: .mp4 or .gif."),
        show: Optional[str] = typer.Option(None, "--show", help="A scalar signal to caption each panel with, as it runs (e.g. speed or height)."),
        size: int = typer.Option(240, "--size", min=16, max=1024, help="Pixels per panel side."),
        fps: Optional[int] = typer.Option(None, "--fps", min=1, max=240),
        max_steps: Optional[int] = typer.Option(None, "--max-steps", min=1, help="Env steps at most (default the run's episode length)."),
        every: int = typer.Option(1, "--every", min=1, help="Keep a frame every this many agent steps (a whole episode in a small file)."),
        seed: int = typer.Option(0, "--seed"),
    ) -> None:
        """Roll the policy once under each --reward and write the rollouts side by side as one video."""

        def body():
            from rcrl_backend.video import play as play_video

            configure_jax()
            rewards = [None if r == "nominal" else r for r in reward] or [None]
            doc = play_video(existing(run_dir), rewards, out, show=show, seed=seed, size=size, fps=fps,
                             max_steps=max_steps, every=every)
            shown = "; ".join(f"{r}: mean {show} {v:.2f}" for r, v in doc["shown"].items() if v is not None)
            typer.echo(f"wrote {doc['file']} ({doc['frames']} frames at {doc['fps']} fps)" + (f"; {shown}" if shown else ""))

        run(lambda: _command(body))

    @app.command()
    def finetune(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        reward: str = typer.Option(..., "--reward", help="The target reward, e.g. 'stand_at(h=0.5)'; on a continuous family, a member inside its support."),
        steps: int = typer.Option(..., "--steps", min=1, help="Env steps of finetuning."),
        out: Optional[Path] = typer.Option(None, "--out", help="New run directory (default RUN-ft-<reward>)."),
        seed: Optional[int] = typer.Option(None, "--seed"),
        force: bool = typer.Option(False, "--force", help="Start over in an existing output directory."),
        wandb: Optional[str] = typer.Option(None, "--wandb", metavar="PROJECT", help=WANDB_HELP),
        mlflow: Optional[str] = typer.Option(None, "--mlflow", metavar="URI", help=MLFLOW_HELP),
        early_stop: Optional[int] = typer.Option(None, "--early-stop", min=1, metavar="N", help=EARLY_STOP_HELP),
    ) -> None:
        """Load actor and critic, re-init the optimizer, condition on the target reward (its row of a finite family, its standardized vector in a continuous one) and train on it."""

        def body():
            from rcrl_backend import api

            hooks = _callbacks(wandb, mlflow, early_stop)
            configure_jax()
            with _stop_on_ctrl_c() as stop:
                result = api.Run(existing(run_dir)).finetune(reward, steps, out=out, seed=seed, force=force,
                                                             stop=stop, callbacks=hooks)
            _done(result)

        run(lambda: _command(body))

    @app.command()
    def sweep(
        sweep_file: Path = typer.Argument(..., help="A sweep file (YAML): specs x families x variants x seeds x overrides."),
        address: Optional[str] = typer.Option(None, "--address", help="An existing Ray cluster (default: a local Ray on this machine)."),
        cpus_per_trial: Optional[float] = typer.Option(None, "--cpus-per-trial", min=0.01, help="CPUs Ray reserves per trial (default: the file's, else every core of a node)."),
        dry_run: bool = typer.Option(False, "--dry-run", help="List the trials and what a run would do; run nothing."),
    ) -> None:
        """Run a sweep on Ray: one run directory per trial; a rerun skips finished trials and resumes the others."""
        failed = []

        def body():
            from rcrl_backend import sweep as sweeps
            from rcrl_backend.errors import Interrupted

            plan = sweeps.load(existing(sweep_file))
            if dry_run:
                if not _print_trials(plan, sweeps):
                    failed.append("dry run")
                return
            with _stop_on_ctrl_c() as stop:
                results = sweeps.run(plan, address=address, cpus_per_trial=cpus_per_trial, stop=stop,
                                     trial_fn=_sweep_trial)
            _print_outcomes(results, plan.out / sweeps.INDEX)
            failed.extend(r for r in results if r["status"] == "failed")
            if any(r["status"] in ("interrupted", "cancelled") for r in results):
                raise Interrupted("sweep interrupted; the trials kept their checkpoints: rerun the same "
                                  "command to resume them", plan.out)

        run(lambda: _command(body) or (EXIT_SPEC_ERROR if failed else 0))


def _sweep_trial(trial):
    """One trial in a Ray worker, as `train` runs: the compilation cache, and Ray's cancel (a
    SIGINT in the worker) stops the run after a checkpoint."""
    from rcrl_backend import sweep

    configure_jax()
    with _stop_on_ctrl_c() as stop:
        return sweep.run_trial(trial, stop)


def _print_trials(plan, sweeps) -> bool:
    """The dry run: the count first, then what a run would do (the first trials listed, all
    counted); -> whether every trial would start."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(f"{plan.count} trials of {plan.steps} env steps in {plan.out}", markup=False, highlight=False)
    preview = sweeps.preview(plan)
    view = Table(title=None if plan.count <= len(preview["rows"]) else f"the first {len(preview['rows'])}")
    view.add_column("trial (<spec>-<variant>-<family>-s<seed>[-<field>=<value>...])", overflow="fold")
    view.add_column("a run would", overflow="fold")
    for name, what in preview["rows"]:
        view.add_row(name, what)
    console.print(view)
    words = {"new": "start", "resume": "resume", "finished": "skip", "fail": "fail"}
    console.print(", ".join(f"{words[k]} {n}" for k, n in preview["todo"].items()) +
                  f"; {preview['checked']} of {preview['settings']} settings checked in full", markup=False,
                  highlight=False)
    for name, problem in list(preview["failed"].items())[:10]:
        console.print(f"would fail: {name}: {problem}", markup=False, highlight=False, soft_wrap=True)
    return not preview["todo"].get("fail")


def _print_outcomes(results: list[dict], index: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    view = Table(title="sweep")
    view.add_column("trial", overflow="fold")
    for col in ("status", "steps", "last eval"):
        view.add_column(col, justify="left" if col == "status" else "right", no_wrap=True)
    for r in results:
        ev = "-" if r["last_eval"] is None else f"{r['last_eval']:.1f}"
        view.add_row(r["name"], r["status"], str(r["env_steps"]), ev)
    console = Console()
    console.print(view)
    for r in results:
        if r["status"] == "failed":
            console.print(f"failed: {r['name']}: {r['error']}; log {r['log']}", markup=False, highlight=False,
                          soft_wrap=True)
    console.print(f"wrote {index}", markup=False, highlight=False)


def _print_sweep(doc: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    how = "each member" if doc["conditioning"] == "member" else \
        f"the nominal (one set of {doc['rollouts']} rollouts judged under every member's reward)"
    view = Table(title=f"{doc['run']}: family '{doc['family']}', conditioning on {how}, "
                       f"{doc['episodes']} episodes each")
    for col in ("#", "member", "return", "std", "length"):
        view.add_column(col, justify="right" if col != "member" else "left")
    for e in doc["members"]:
        view.add_row(str(e["member"]), e["label"], f"{e['return']:.1f}", f"{e['return_std']:.1f}", f"{e['length']:.0f}")
    console = Console()
    console.print(view)
    console.print(f"wrote {', '.join(doc['files'])}", markup=False, highlight=False)


def _print_nominal(doc: dict) -> None:
    line = (f"{doc['run']}: nominal return {doc['return']:.1f} +- {doc['return_std']:.1f} over {doc['episodes']} "
            f"episodes (env's own {doc['env_return']:.1f}, length {doc['length']:.0f})")
    for task, r in doc.get("tasks", {}).items():
        line += f"\n  {task}: {r['return']:.1f} +- {r['return_std']:.1f}"
    typer.echo(line)
    typer.echo(f"wrote {', '.join(doc['files'])}")
