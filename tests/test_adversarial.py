"""The adversarial corpus: specs a hostile user would write, by class, each with its expected outcome.

Every file under `tests/adversarial/<class>/` starts with a header the tests read:

    # expect: error E306 line 5 [col 36] [mentions "text"]   the first error: code (optional), line
    # expect: warning W701 line 7 [mentions "text"]          checks, warns there, and runs
    # expect: ok                                             checks without warnings (W201 aside) and runs
    # expect: checks                                         checks; compiling may only raise SpecError
    # expect: clean [line 3]                                 any outcome but a traceback (an error at line 3)
    # expect: error line 2 unless Box2D is installed         ... and ok where that module can be imported

"Runs" means: compiles, and its NumPy and JAX rewards agree, are finite where the proven interval
is finite and stay inside it, on real env values and every family's psi (`adversarial/evaluate.py`).
Nothing but `SpecError` may ever come out of the library, and the source line printed under a
diagnostic is the line it reports.
"""

from __future__ import annotations

import importlib.util
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rewardlang
from adversarial.evaluate import assert_runs
from rewardlang.cli import app
from rewardlang.diagnostics import SHOWN, SpecError, render

CORPUS = Path(__file__).parent / "adversarial"
FILES = sorted(CORPUS.glob("*/*.rew"))
HEADER = re.compile(
    r'# expect: (?P<kind>ok|checks|clean|error|warning)(?: (?P<code>[EW]\d{3}))?(?: line (?P<line>\d+))?'
    r'(?: col (?P<col>\d+))?(?: mentions "(?P<mentions>[^"]*)")?(?: unless (?P<unless>\w+) is installed)?'
    r'[ \t]*(?:\r\n|\r|\n)')


@dataclass(frozen=True)
class Expect:
    kind: str
    code: str | None
    line: int | None
    col: int | None
    mentions: str | None


def expectation(path: Path) -> Expect:
    match = HEADER.match(path.read_bytes().decode("utf-8"))
    assert match, f"{path} has no '# expect: ...' header"
    g = match.groupdict()
    if g["unless"] and importlib.util.find_spec(g["unless"]) is not None:
        return Expect("ok", None, None, None, None)
    return Expect(g["kind"], g["code"], g["line"] and int(g["line"]), g["col"] and int(g["col"]), g["mentions"])


def source_lines(text: str) -> list[str]:
    """Lines as a user's editor shows them: LF, CRLF and a lone CR end a line; nothing else does."""
    return re.split(r"\r\n|\r|\n", text)


def assert_rendered_at_its_line(diag, source: str) -> None:
    """The line printed under the headline is the reported line, with the caret under the span."""
    out = render(diag, source).split("\n")
    shown = re.match(r"^ *(\d+) \| (.*)$", out[1]) if len(out) > 1 else None
    assert shown, f"no source line under {out[0]}"
    assert int(shown.group(1)) == diag.span.line
    line = source_lines(source)[diag.span.line - 1].expandtabs(1)
    shown_as_space = re.sub("[\f\v\x1c-\x1f\x85\u2028\u2029]", " ", line)  # would move a terminal's cursor
    if len(shown_as_space) <= SHOWN:
        assert shown.group(2) == shown_as_space, out[0]
        return
    inner = shown.group(2).removeprefix("...")  # a long line: the part around the caret, cut with ellipses
    start = len(shown.group(2)) - len(inner)
    inner = inner.removesuffix("...")
    assert len(inner) == SHOWN and inner in shown_as_space, out[0]
    caret = out[2].index("^") - (len(out[1]) - len(shown.group(2)))
    offset = shown_as_space.index(inner)
    assert shown_as_space[offset + caret - start] == shown_as_space[diag.span.col - 1], out[0]


def outcome(path: Path):
    """(spec, None) or (None, SpecError): anything else propagates and fails the test."""
    try:
        return rewardlang.load(path), None
    except SpecError as err:
        return None, err


def first_error(err: SpecError):
    return next(d for d in err.diagnostics if d.is_error)


def assert_matches(diag, expect: Expect) -> None:
    where = f"{diag.code} at {diag.span.line}:{diag.span.col}: {diag.message}"
    if expect.code:
        assert diag.code == expect.code, where
    if expect.line:
        assert diag.span.line == expect.line, where
    if expect.col:
        assert diag.span.col == expect.col, where
    if expect.mentions:
        assert expect.mentions.lower() in f"{diag.message} {diag.hint or ''}".lower(), (where, diag.hint)


def assert_compiles_and_runs(spec) -> None:
    assert_runs(spec, rewardlang.compile(spec))


@pytest.mark.parametrize("path", FILES, ids=[f"{p.parent.name}/{p.stem}" for p in FILES])
def test_corpus_spec_meets_its_expectation(path):
    expect = expectation(path)
    source = path.read_bytes().decode("utf-8")
    spec, err = outcome(path)
    for d in (err.diagnostics if err else spec.warnings):
        if d.span.file == str(path):
            assert_rendered_at_its_line(d, source)
    if expect.kind == "error":
        assert err is not None, "the spec checks, but it should be an error"
        assert_matches(first_error(err), expect)
    elif expect.kind == "clean":
        if err is not None:
            assert_matches(first_error(err), expect)
        else:
            assert_compiles_and_runs(spec)
    else:
        assert err is None, f"the spec should check: {err}"
        if expect.kind == "warning":
            found = [d for d in spec.warnings if d.code == expect.code]
            assert found, f"no {expect.code} among {[(d.code, d.span.line) for d in spec.warnings]}"
            assert any(d.span.line == expect.line for d in found), [d.span.line for d in found]
        if expect.kind == "ok":
            assert [d for d in spec.warnings if d.code != "W201"] == []
        if expect.kind == "checks":
            try:
                compiled = rewardlang.compile(spec)
            except SpecError:
                return
            assert_runs(spec, compiled)
        else:
            assert_compiles_and_runs(spec)


def test_corpus_covers_every_class_with_several_files():
    classes = {p.parent.name for p in FILES}
    assert {"numerics", "ranges", "scalar", "envs", "runs", "diagnostics", "builtins"} <= classes
    assert all(sum(p.parent.name == c for p in FILES) >= 8 for c in classes)


# --- the same files through `rewardlang check` -----------------------------------------------

SAMPLE = FILES[::3]


@pytest.mark.parametrize("path", SAMPLE, ids=[f"{p.parent.name}/{p.stem}" for p in SAMPLE])
def test_check_command_gives_the_documented_exit_code(path):
    expect = expectation(path)
    result = CliRunner().invoke(app, ["check", str(path)])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    if expect.kind == "error":
        assert result.exit_code == 1, result.output
        assert f"{path}:{expect.line}:" in result.stderr
    elif expect.kind == "clean":
        assert result.exit_code in (0, 1), result.output
    else:
        assert result.exit_code == 0, result.output
    as_json = CliRunner().invoke(app, ["check", str(path), "--json"])
    report = json.loads(as_json.stdout)
    assert report["ok"] is (result.exit_code == 0)


RUNNABLE = [p for p in FILES if expectation(p).kind in ("ok", "warning")][::4]


@pytest.mark.parametrize("path", RUNNABLE, ids=[f"{p.parent.name}/{p.stem}" for p in RUNNABLE])
def test_validate_rolls_a_spec_that_checks(path):
    """validate's exit code says whether the spec matches the env's reward (0 or 1), never a crash."""
    result = CliRunner().invoke(app, ["validate", str(path), "--steps", "20", "--json"])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert result.exit_code in (0, 1)
    assert json.loads(result.stdout)["steps"] >= 20


# --- generated specs too large to commit ------------------------------------------------------

HOPPER = 'env dmc("hopper", "stand")\nsignal h = physics.height()\nsignal v = physics.speed()\n'


def test_a_ten_thousand_line_chain_of_terms_checks_and_compiles():
    chain = "\n".join(["term t0 = v"] + [f"term t{i} = t{i - 1} + 0.0001 * h" for i in range(1, 10_000)])
    spec = rewardlang.loads(HOPPER + chain + "\nreward r = sum(1.0 * t9999)\n", "chain.rew")
    assert spec.terms["t9999"].shape == ()
    assert_compiles_and_runs(spec)


def test_a_sum_of_three_thousand_arguments_checks_and_compiles():
    wide = ", ".join(f"{0.001 * (i % 7 - 3):g} * v" for i in range(3000))
    spec = rewardlang.loads(HOPPER + f"term wide = sum({wide})\nreward r = sum(1.0 * wide, 0.1 * h)\n", "wide.rew")
    assert spec.terms["wide"].shape == ()
    assert_compiles_and_runs(spec)


def test_a_perturbed_sum_of_six_hundred_slots_compiles():
    wide = ", ".join(f"{0.001 * (i + 1):g} * v" for i in range(600))
    spec = rewardlang.loads(HOPPER + f"reward r = sum({wide})\nfamily prc = perturb(r, loguniform(0.5, 2), size=2)\n",
                            "slots.rew")
    assert len(spec.rewards["r"].combination.slots) == 600
    assert_compiles_and_runs(spec)


def test_a_reward_that_reads_no_signal_has_one_value_per_transition():
    spec = rewardlang.loads(HOPPER + "param k = 1 in [0.5, 2]\nreward r = sum(k * 2)\n"
                            "family g = grid(r, k in [0.5, 2])\n", "constant.rew")
    compiled = rewardlang.compile(spec)
    stored = compiled.store({"h": np.zeros(5), "v": np.zeros(5)})
    psi = compiled.family("g").members[:, None, :]  # (3, 1, p) against (5, k): (3, 5)
    assert compiled.reward_np(psi, stored).shape == (3, 5)
    assert compiled.reward(psi, stored).shape == (3, 5)


# --- the CLI with bad paths and arguments -----------------------------------------------------

OK_SPEC = Path(__file__).parents[1] / "specs" / "dmc" / "cheetah_run.rew"
NO_ENV = CORPUS / "envs" / "no_env_line.rew"


def invoke(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    return result


def test_check_json_on_a_missing_file_prints_json(tmp_path):
    result = invoke("check", tmp_path / "nope.rew", "--json")
    assert result.exit_code == 2
    assert json.loads(result.stdout)["ok"] is False


def test_check_json_on_a_directory_prints_json(tmp_path):
    result = invoke("check", tmp_path, "--json")
    assert result.exit_code == 2
    assert json.loads(result.stdout)["ok"] is False


def test_check_json_on_a_file_that_is_not_utf8_prints_json(tmp_path):
    path = tmp_path / "latin1.rew"
    path.write_bytes(b"# caf\xe9\nreward r = sum(1)\n")
    result = invoke("check", path, "--json")
    assert result.exit_code == 1
    assert json.loads(result.stdout)["diagnostics"][0]["line"] == 1


def test_validate_of_a_directory_is_a_usage_error(tmp_path):
    result = invoke("validate", tmp_path, "--steps", 5)
    assert result.exit_code == 2


def test_validate_without_an_env_line_is_a_clean_error():
    result = invoke("validate", NO_ENV, "--steps", 5)
    assert result.exit_code in (1, 2)
    assert "env" in result.output


@pytest.mark.parametrize("where", ["below_a_file", "a_directory"])
def test_validate_with_a_bad_plot_path_is_a_usage_error(tmp_path, where):
    (tmp_path / "file").write_text("x")
    (tmp_path / "plots.png").mkdir()
    plot = {"below_a_file": tmp_path / "file" / "p.png", "a_directory": tmp_path / "plots.png"}[where]
    result = invoke("validate", OK_SPEC, "--steps", 5, "--plot", plot)
    assert result.exit_code == 2


def test_compile_into_a_path_below_a_file_is_a_usage_error(tmp_path):
    (tmp_path / "file").write_text("x")
    result = invoke("compile", OK_SPEC, "-o", tmp_path / "file" / "out")
    assert result.exit_code == 2


def test_train_into_a_path_below_a_file_is_a_usage_error(tmp_path):
    (tmp_path / "file").write_text("x")
    result = invoke("train", OK_SPEC, "--steps", 1, "--preset", "cpu-small", "--out", tmp_path / "file" / "run")
    assert result.exit_code == 2


def test_validate_reports_observed_values_outside_a_declared_range():
    result = invoke("validate", CORPUS / "ranges" / "declared_range_narrower_than_the_env.rew", "--steps", 200,
                    "--json")
    report = json.loads(result.stdout)
    assert any("speed" in w["message"] and "declared" in w["message"] for w in report["warnings"]), report["warnings"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A run directory with a checkpoint: a few env steps of cheetah-run, before any update."""
    tmp = tmp_path_factory.mktemp("run")
    config = tmp / "tiny.json"
    config.write_text(json.dumps({"agent": {"warmup_steps": 100, "critic_width": 16, "actor_width": 16,
                                            "batch_size": 8}, "eval_every": 10_000, "checkpoint_every": 4,
                                  "log_every": 4, "buffer_capacity": 100, "max_episode_steps": 50}))
    result = invoke("train", OK_SPEC, "--preset", "cpu-small", "--config", config,
                    "--steps", 4, "--out", tmp / "run")
    assert result.exit_code == 0, result.output
    return tmp / "run"


def test_finetune_reward_errors_point_into_the_argument(tiny_run, tmp_path):
    result = invoke("finetune", tiny_run, "--reward", "nope(x=1)", "--steps", 4, "--out", tmp_path / "ft")
    assert result.exit_code == 1
    lines = result.output.splitlines()
    shown = [i for i, line in enumerate(lines[:-1]) if line.endswith("| nope(x=1)")]
    assert shown, result.output  # the argument is the source line under the diagnostic
    assert lines[shown[0] + 1].index("^") == lines[shown[0]].index("nope"), result.output
    assert not (tmp_path / "ft").exists()


@pytest.mark.parametrize("reward", ["run\nfamily extra = set(run)", "run_at(v=3) term x = 1",
                                    "run_at(v=3)\nnominal run"])
def test_finetune_reward_with_extra_declarations_is_rejected(tiny_run, tmp_path, reward):
    result = invoke("finetune", tiny_run, "--reward", reward, "--steps", 4, "--out", tmp_path / "ft")
    assert result.exit_code in (1, 2)
    assert not (tmp_path / "ft").exists()
