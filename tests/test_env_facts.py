"""`check`'s cache of env facts: a warm check reads no env library and reports what binding the
env reports; a signal the entry lacks binds the env and joins it; failures are never cached; an
upgrade of the env's library starts a new entry."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import rewardlang
from rewardlang.check import env_facts
from rewardlang.diagnostics import SpecError

ROOT = Path(__file__).resolve().parent.parent
WALKER = ROOT / "specs" / "dmc" / "walker_walk.rew"


def _facts(spec):
    return {n: (s.shape, s.interval) for n, s in spec.signals.items()}, \
        {n: t.interval for n, t in spec.terms.items()}, [str(w) for w in spec.warnings]


def test_a_warm_check_equals_a_live_one_and_imports_no_env_library(tmp_path, monkeypatch):
    monkeypatch.setenv("REWARDLANG_CACHE", str(tmp_path))
    live = rewardlang.load(WALKER)
    first = rewardlang.load(WALKER, cached_env=True)  # binds, and fills the entry
    (entry,) = tmp_path.glob("envfacts-*.json")
    assert set(json.loads(entry.read_text())["sources"]) == {"physics.torso_height()", "physics.torso_upright()",
                                                           "physics.horizontal_velocity()"}
    warm = rewardlang.load(WALKER, cached_env=True)
    assert _facts(live) == _facts(first) == _facts(warm)
    program = ("import sys, rewardlang; rewardlang.load(sys.argv[1], cached_env=True); "
               "print(any(m.startswith(('dm_control', 'mujoco')) for m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", program, str(WALKER)], capture_output=True, text=True, check=True,
                          env={"REWARDLANG_CACHE": str(tmp_path), "PATH": ""})
    assert done.stdout.strip() == "False"


def test_new_signals_join_the_entry_and_failures_stay_out(tmp_path, monkeypatch):
    monkeypatch.setenv("REWARDLANG_CACHE", str(tmp_path))
    text = WALKER.read_text()
    rewardlang.loads(text, str(WALKER), cached_env=True)
    added = text + "\nsignal tilt = physics.named.data.xpos.torso[2]\nterm t = tilt\n"
    spec = rewardlang.loads(added, str(WALKER), cached_env=True)
    assert spec.signals["tilt"].shape == ()
    (entry,) = tmp_path.glob("envfacts-*.json")
    assert "physics.named.data.xpos.torso[2]" in json.loads(entry.read_text())["sources"]
    broken = text + "\nsignal bad = physics.no_such_method()\nterm b = bad\n"
    for _ in range(2):  # the binding's own diagnostic, each time
        with pytest.raises(SpecError) as err:
            rewardlang.loads(broken, str(WALKER), cached_env=True)
        assert [d.code for d in err.value.diagnostics] == ["E802"]
    assert "physics.no_such_method()" not in json.loads(entry.read_text())["sources"]


def test_an_upgrade_of_the_env_library_starts_a_new_entry(tmp_path, monkeypatch):
    monkeypatch.setenv("REWARDLANG_CACHE", str(tmp_path))
    rewardlang.load(WALKER, cached_env=True)
    real = env_facts.metadata.version
    monkeypatch.setattr(env_facts.metadata, "version", lambda name: "99.0" if name == "dm-control" else real(name))
    rewardlang.load(WALKER, cached_env=True)
    assert len(list(tmp_path.glob("envfacts-*.json"))) == 2
    (tmp_path / next(iter(tmp_path.glob("envfacts-*.json"))).name).write_text("{torn")
    rewardlang.load(WALKER, cached_env=True)  # an unreadable entry is rebuilt
