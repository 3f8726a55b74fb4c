"""`docs/tutorial.md` runs: its spec files are written out, and its commands run in order, at tiny
sizes (fewer steps, episodes, members and frames), each exiting 0."""

import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rewardlang.cli import app

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial.md"
TINY = [("--steps 40000", "--steps 300 --eval-episodes 1 --eval-every 300 --checkpoint-every 300"),
        ("--steps 500", "--steps 100"), ("--episodes 2", "--episodes 1 --members 2"),
        ("--episodes 5", "--episodes 1"), ("-o runs/tutorial-steer.mp4", "--max-steps 10 --size 32 -o runs/tutorial-steer.mp4")]


def blocks(text: str, kind: str) -> list[str]:
    """The fenced code blocks whose info string is `kind` ("" for none), in order."""
    out, current, info = [], None, None
    for line in text.splitlines():
        if line.startswith("```"):
            if current is None:
                current, info = [], line[3:].strip()
            else:
                if info == kind:
                    out.append("\n".join(current) + "\n")
                current = None
        elif current is not None:
            current.append(line)
    return out


def test_the_tutorial_runs(tmp_path, monkeypatch):
    text = TUTORIAL.read_text()
    specs = [b for b in blocks(text, "") if b.startswith("# tutorial/")]
    assert len(specs) == 3
    for spec in specs:
        path = tmp_path / spec.splitlines()[0].removeprefix("# ").strip()
        path.parent.mkdir(exist_ok=True)
        path.write_text(spec)
    commands = [line for b in blocks(text, "bash") for line in b.splitlines() if line.strip()]
    assert [c.split()[1] for c in commands] == ["check", "validate", "check", "validate", "validate", "train", "eval",
                                                "eval", "export", "export", "play"]
    monkeypatch.chdir(tmp_path)
    for command in commands:
        for full, tiny in TINY:
            command = command.replace(full, tiny)
        args = shlex.split(command)
        assert args[0] == "rewardlang"
        result = CliRunner().invoke(app, args[1:])
        assert result.exit_code == 0, f"{command}\n{result.output}"
    for name in ("tutorial-policy.npz", "tutorial-actor.onnx", "tutorial-steer.mp4"):
        assert (tmp_path / "runs" / name).is_file()


@pytest.mark.parametrize("spec", ["half_cheetah", "cheetah"])
def test_the_tutorials_specs_equal_the_shipped_ones_reward(spec):
    """The tutorial's specs are the shipped specs' (the same env reward, checked by the specs' tests)."""
    text = TUTORIAL.read_text()
    body = next(b for b in blocks(text, "") if b.startswith(f"# tutorial/{spec}.rew"))
    shipped = {"half_cheetah": "specs/gym/half_cheetah.rew", "cheetah": "specs/dmc/cheetah_run.rew"}[spec]
    strip = lambda s: [line.split("#")[0].split() for line in s.splitlines() if line.split("#")[0].strip()]  # noqa: E731
    ours = {" ".join(w) for w in strip(body) if w[0] in ("term", "reward", "signal")}
    theirs = {" ".join(w) for w in strip((TUTORIAL.parent.parent / shipped).read_text()) if w[0] in ("term", "reward", "signal")}
    assert ours <= theirs
