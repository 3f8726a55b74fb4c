"""The backbone registry and the config that names a backbone."""

import pytest
from typer.testing import CliRunner

from rcrl_backend import agents
from rcrl_backend.api import _config
from rcrl_backend.config import TrainConfig, build
from rcrl_backend.errors import UsageError
from rewardlang.cli import app


def test_a_saved_config_finds_its_backbone_again():
    cfg = build("simbav2", "cpu-small", {"agent": {"alpha": 0.25}})
    again = TrainConfig.model_validate_json(cfg.model_dump_json())
    assert type(again.agent) is agents.get("simbav2").config and again == cfg
    assert again.agent.name == "simbav2" and again.agent.critic_width == 256 and again.agent.alpha == 0.25


def test_a_config_without_a_backbone_name_is_simbav2():
    assert TrainConfig(agent={"critic_width": 64}).backbone is agents.get("simbav2")


def test_a_field_of_another_backbone_is_refused():
    with pytest.raises(ValueError, match="not_a_field"):
        TrainConfig(agent={"name": "simbav2", "not_a_field": 1})


def test_unknown_agents_and_presets_are_usage_errors_naming_the_known_ones():
    with pytest.raises(UsageError, match="simbav2"):
        _config("nope", None, None, {})
    with pytest.raises(UsageError, match="cpu-small"):
        _config("simbav2", "huge", None, {})
    with pytest.raises(UsageError, match="names 'other'"):
        _config("simbav2", None, {"agent": {"name": "other"}}, {})
    result = CliRunner().invoke(app, ["train", "specs/dmc/cheetah_run.rew", "--agent", "nope"])
    assert result.exit_code == 2 and "simbav2" in result.output


def test_options_reach_the_loop_or_the_agent_by_name():
    cfg = _config(None, "cpu-small", {"eval_every": 7}, {"steps": 10, "warmup_steps": 3, "alpha": 0.1})
    assert (cfg.steps, cfg.eval_every, cfg.agent.warmup_steps, cfg.agent.alpha) == (10, 7, 3, 0.1)


def test_a_backbone_name_is_registered_once():
    with pytest.raises(ValueError, match="twice"):
        agents.register("simbav2")(type("Again", (), {}))
    assert agents.names().count("simbav2") == 1


def test_every_backbone_has_a_gpu_preset_and_a_saved_ensemble_mode_loads_again():
    for name in agents.names():
        if "gpu" in agents.get(name).presets:
            cfg = build(name, "gpu")
            assert cfg.agent.ensemble == "vmap"
            assert TrainConfig.model_validate_json(cfg.model_dump_json()) == cfg
    assert {"simbav2", "brc"} <= {n for n in agents.names() if "gpu" in agents.get(n).presets}


def test_the_gpu_check_script_parses_and_stops_at_once_without_a_gpu(tmp_path):
    import shutil
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "benchmarks" / "gpu_check.sh"
    assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
    if shutil.which("nvidia-smi"):
        pytest.skip("a GPU driver is installed here: the script would go on to install and benchmark")
    done = subprocess.run(["bash", str(script), str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "no GPU visible" in done.stderr
    assert not (tmp_path / "out" / "venv").exists()
