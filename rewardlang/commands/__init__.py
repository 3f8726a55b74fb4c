"""The bodies of the CLI's commands: each returns an exit code; spec errors raise `SpecError`
(the CLI prints them and exits 1) unless the command reports them itself as JSON."""

from __future__ import annotations

import json
import sys

from rewardlang.diagnostics import SpecError
from rewardlang.errors import EXIT_SPEC_ERROR, EXIT_USAGE


def unreadable(path, exc: OSError) -> int:
    """A file that cannot be read is a usage error, not a spec error."""
    print(f"error: cannot read {path}: {exc.strerror or exc}", file=sys.stderr)
    return EXIT_USAGE


def errors_as_json(err: SpecError) -> int:
    print(json.dumps({"ok": False, "diagnostics": [d.to_dict() for d in err.diagnostics]}, indent=2))
    return EXIT_SPEC_ERROR
