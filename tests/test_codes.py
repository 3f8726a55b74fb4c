"""The diagnostic codes' registry: it holds exactly the codes the language raises, each example
reports its code, `rewardlang explain` prints them and docs/errors.md is generated from them."""

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

import rewardlang
from rewardlang.cli import app
from rewardlang.codes import CODES, explain, markdown
from rewardlang.diagnostics import SpecError

ROOT = Path(__file__).resolve().parent.parent


def test_the_registry_holds_exactly_the_codes_the_language_raises():
    raised = set()
    for path in (ROOT / "rewardlang").rglob("*.py"):
        if path.name != "codes.py":
            raised |= set(re.findall(r"""["']([EW]\d{3})["']""", path.read_text()))
    assert raised == set(CODES)


def _reported(source: str) -> set[str]:
    """The codes loading, then compiling, `source` reports (errors or warnings)."""
    try:
        spec = rewardlang.loads(source, "example.rew")
    except SpecError as err:
        return {d.code for d in err.diagnostics}
    found = {d.code for d in spec.warnings}
    try:
        compiled = rewardlang.compile(spec)
    except SpecError as err:
        return found | {d.code for d in err.diagnostics}
    return found | {d.code for d in compiled.warnings}


@pytest.mark.parametrize("code", [c for c in CODES if CODES[c].example])
def test_each_example_reports_its_code(code):
    assert code in _reported(CODES[code].example)


def test_most_codes_have_an_example():
    without = [c for c in CODES.values() if not c.example]
    assert len(without) <= 8, [c.code for c in without]
    for c in CODES.values():
        assert c.title and len(c.explanation) > 40


def test_docs_errors_md_is_generated_from_the_registry():
    assert (ROOT / "docs" / "errors.md").read_text() == markdown()


def test_explain_prints_a_code_and_lists_them_all():
    runner = CliRunner()
    result = runner.invoke(app, ["explain", "e504"])
    assert result.exit_code == 0 and result.output == explain("E504") and "float32" in result.output
    listed = runner.invoke(app, ["explain"])
    assert listed.exit_code == 0 and all(code in listed.output for code in CODES)
    unknown = runner.invoke(app, ["explain", "E599"])
    assert unknown.exit_code == 2 and "no diagnostic code E599" in unknown.output
    assert re.search(r"did you mean '[EW]\d{3}'\?|lists them all", unknown.output)


def test_check_points_at_explain(tmp_path):
    spec = tmp_path / "bad.rew"
    spec.write_text(CODES["E201"].example)
    result = CliRunner().invoke(app, ["check", str(spec)])
    assert result.exit_code == 1 and "rewardlang explain E201" in result.output
