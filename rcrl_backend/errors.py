"""The typed errors of the backend's commands; only the command line turns them into exit codes
(`rewardlang.errors` holds the codes).

`UsageError` (exit 2, the language's own): a command was called wrongly (a missing run, a bad
option or config value).
`Diverged` (exit 3): a loss or a parameter became non-finite; nothing after the last good
checkpoint was saved. `Interrupted` (exit 130): the run stopped on request after saving a
checkpoint, from which `resume` continues.
"""

from __future__ import annotations

from pathlib import Path

from rewardlang.errors import UsageError

__all__ = ["UsageError", "Diverged", "Interrupted", "DamagedCheckpoint"]




class Diverged(Exception):
    """A loss or a parameter became NaN/inf."""


class Interrupted(Exception):
    """The run stopped on request; `checkpoint` holds its state."""

    def __init__(self, message: str, checkpoint: Path):
        super().__init__(message)
        self.checkpoint = checkpoint


class DamagedCheckpoint(UserWarning):
    """A checkpoint was skipped because it is damaged; an older one was used instead."""
