"""Offscreen OpenGL for dm_control: which backend renders in this process.

dm_control reads `MUJOCO_GL` once, when its rendering module loads. `select` picks the backend for
this process: a user's own `MUJOCO_GL` as it is, otherwise the first of EGL and OSMesa that can
create a context, each tried in a child process (a failed try can leave PyOpenGL bound to the wrong
platform in this one). If dm_control was loaded without a renderer (the bindings load it so on a
headless machine when only rewards are needed), its rendering module is reloaded with the chosen
backend. When nothing renders, a UsageError names the system library to install.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

from rewardlang.errors import UsageError

BACKENDS = {"egl": "libegl1 with Mesa's EGL driver (Debian/Ubuntu: libegl1 libegl-mesa0)",
            "osmesa": "libosmesa6 (OSMesa)"}
DISABLED = ("disable", "disabled", "off", "false", "0")
_PROBE = "from dm_control._render import Renderer; Renderer(max_width=16, max_height=16).free()"


def probe(backend: str) -> str | None:
    """None if dm_control creates an offscreen context with `backend` (tried in a child process),
    else the last line of the error it gave."""
    env = {**os.environ, "MUJOCO_GL": backend}
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=120)
    except subprocess.TimeoutExpired:
        return "creating a context did not finish in 120 s"
    if done.returncode == 0:
        return None
    lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {done.returncode}"


def no_gl_message(failures: dict[str, str]) -> str:
    tried = "; ".join(f"{name}: {why}" for name, why in failures.items())
    return (f"rendering needs offscreen OpenGL, and no backend works ({tried}); install "
            f"{' or '.join(BACKENDS[name] for name in failures)}, or set MUJOCO_GL to a backend that works")


def select() -> str:
    """Make dm_control render offscreen in this process; -> the backend (see the module docstring)."""
    loaded = sys.modules.get("dm_control._render")
    if loaded is not None and loaded.BACKEND in ("egl", "osmesa", "glfw"):
        return loaded.BACKEND
    chosen = os.environ.get("MUJOCO_GL")
    if chosen is not None and chosen.strip().lower() in DISABLED:
        raise UsageError(f"MUJOCO_GL={chosen} turns rendering off, and rendering needs it: unset "
                         f"MUJOCO_GL (EGL, then OSMesa, is picked) or set MUJOCO_GL=egl")
    if chosen is None:
        failures = {}
        for name in BACKENDS:
            failures[name] = probe(name)
            if failures[name] is None:
                chosen = name
                break
        else:
            raise UsageError(no_gl_message(failures))
        os.environ["MUJOCO_GL"] = chosen
    try:
        if loaded is None:
            loaded = importlib.import_module("dm_control._render")
        else:
            loaded = importlib.reload(loaded)
        loaded.Renderer(max_width=16, max_height=16).free()
    except Exception as err:  # noqa: BLE001 - whatever the GL stack raises, the advice is the same
        raise UsageError(f"MUJOCO_GL={chosen}: dm_control cannot render offscreen ({err}); install "
                         f"{BACKENDS.get(chosen, 'what that backend needs')}, or unset MUJOCO_GL to let EGL, "
                         f"then OSMesa, be picked") from None
    return loaded.BACKEND
