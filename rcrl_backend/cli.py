"""`rewardlang train / eval / finetune`: typer commands registered onto the rewardlang app.

Imports nothing heavy at module level (JAX and the envs load inside the command bodies), so that
`rewardlang check` starts fast. Exit codes: 0 ok, 1 spec error, 2 usage error, 3 training diverged,
130 interrupted by Ctrl-C (after saving a checkpoint).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer, run, existing, UsageError) -> None:
    """Add the backend's commands; `run` maps SpecError/UsageError to exit codes 1/2."""

    @app.command()
    def train(
        spec: Path = typer.Argument(..., help="A .rew file or a compiled artifact directory."),
        family: Optional[str] = typer.Option(None, "--family", help="Family to condition on (RCRL); none = baseline."),
        alpha: Optional[float] = typer.Option(None, "--alpha", min=0.0, max=1.0, help="Nominal fraction of each update batch."),
        steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Total env steps."),
        seed: Optional[int] = typer.Option(None, "--seed"),
        preset: str = typer.Option("simbav2", "--preset", help="simbav2 | cpu-small"),
        config: Optional[Path] = typer.Option(None, "--config", help="JSON/YAML file of config overrides."),
        out: Optional[Path] = typer.Option(None, "--out", help="Run directory (default runs/<spec>-<family>-s<seed>)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out (default runs/<spec>-<family>-s<seed>) from its last checkpoint."),
        force: bool = typer.Option(False, "--force", help="Start over in an existing run directory."),
        no_condition: bool = typer.Option(False, "--no-condition", help="Relabel without conditioning (ablation)."),
        explore_family: bool = typer.Option(False, "--explore-family", help="Act under a member drawn per episode."),
        num_envs: Optional[int] = typer.Option(None, "--num-envs", min=1),
        eval_every: Optional[int] = typer.Option(None, "--eval-every", min=1, help="Env steps between evaluations."),
        eval_episodes: Optional[int] = typer.Option(None, "--eval-episodes", min=1),
        checkpoint_every: Optional[int] = typer.Option(None, "--checkpoint-every", min=1, help="Env steps between checkpoints."),
    ) -> None:
        """Train a (reward-conditioned) SimbaV2 agent on a spec's env and nominal reward."""
        from rcrl_backend.train import run_train

        options = {"family": family, "steps": steps, "seed": seed, "num_envs": num_envs,
                   "eval_every": eval_every, "eval_episodes": eval_episodes,
                   "checkpoint_every": checkpoint_every, "explore_family": explore_family or None,
                   "agent": {"alpha": alpha, "no_condition": no_condition or None}}
        run(lambda: run_train(existing(spec), preset=preset, config_file=config and existing(config),
                              options=options, out=out, resume=resume, force=force, error=UsageError))

    @app.command("eval")
    def eval_(
        run_dir: Path = typer.Argument(..., help="A run directory written by `rewardlang train`."),
        family: Optional[str] = typer.Option(None, "--family", help="Finite family to sweep (default: the run's)."),
        episodes: int = typer.Option(10, "--episodes", min=1, help="Deterministic episodes per member."),
        members: int = typer.Option(33, "--members", min=1, help="Sweep at most this many evenly spaced members."),
        out: Optional[Path] = typer.Option(None, "--out", help="Directory for the table and plot (default RUN/eval)."),
    ) -> None:
        """Zero-shot steering sweep: return of every family member under its own conditioning."""
        from rcrl_backend.evaluate import run_eval

        run(lambda: run_eval(existing(run_dir), family=family, episodes=episodes, out=out, error=UsageError,
                             max_members=members))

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
        from rcrl_backend.train import run_finetune

        run(lambda: run_finetune(existing(run_dir), reward=reward, steps=steps, out=out, seed=seed,
                                 force=force, error=UsageError))
