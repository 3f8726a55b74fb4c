"""Model loading without MuJoCo's `settotalmass` deprecation warning.

MuJoCo 4 warns on every load of a model that uses the `settotalmass` compiler attribute (several
dm_control and gymnasium models do). It is harmless and not the user's to fix, so it is kept out of
the output (and out of the MUJOCO_LOG.TXT file MuJoCo writes); every other warning is passed on.
"""

from __future__ import annotations

import contextlib
import sys

_DEPRECATED = "'settotalmass' is deprecated"


@contextlib.contextmanager
def without_settotalmass_warning():
    import mujoco

    previous = mujoco.get_mju_user_warning()

    def forward(message: str) -> None:
        if _DEPRECATED in message:
            return
        if previous is not None:
            previous(message)
        else:
            print(f"MuJoCo warning: {message}", file=sys.stderr)

    mujoco.set_mju_user_warning(forward)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)
