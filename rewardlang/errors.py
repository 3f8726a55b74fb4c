"""How a command ends: the exit codes of every `rewardlang` command, and the one error that means
"called wrongly". Both packages' command lines read them here; library code raises, and only a
command line turns an error into its exit code.

| code | meaning |
| --- | --- |
| 0 | success |
| 1 | an error in the spec (diagnostics printed with carets); for `sweep`, a trial failed |
| 2 | a usage error: a bad option, a missing or unreadable file, a run directory that may not be used |
| 3 | training diverged (the last good checkpoint is kept) |
| 130 | interrupted by Ctrl-C (after a checkpoint) |
"""

from __future__ import annotations

EXIT_OK, EXIT_SPEC_ERROR, EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


class UsageError(Exception):
    """A command was called wrongly (a missing file, a bad option or config value, a run directory
    it may not use); the message says what to change. Exit code 2."""
