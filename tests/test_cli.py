import json
import re
from pathlib import Path

import pytest

from compassgait import thesis
from compassgait.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "step" in text and "compass-gait" in text.lower()
    assert build_parser().prog == "compassgait"


def test_step_command_prints_all_heights_and_writes_json(tmp_path, capsys):
    out = tmp_path / "step.json"
    assert main(["step", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    rows = [ln for ln in text.splitlines() if re.match(r"^\s+-?0\.\d{3}\s+(yes|no)\b", ln)]
    assert len(rows) == len(thesis.TERRAIN_HEIGHTS_M)
    data = json.loads(out.read_text())
    assert [r["height_m"] for r in data["rows"]] == list(thesis.TERRAIN_HEIGHTS_M)
    ok = [r for r in data["rows"] if not r["fallen"]]
    assert ok and all(r["sct"] > 0 and r["speed_mps"] > 0 for r in ok)


def test_step_command_rejects_bad_weight(capsys):
    assert main(["step", "--w", "1.5"]) == 2
    assert "--w" in capsys.readouterr().err


def test_step_command_rejects_non_physical_state(capsys):
    assert main(["step", "--state", "0", "-0.2", "-70", "0"]) == 2
    assert "X2" in capsys.readouterr().err


def test_readme_python_example_runs():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S)
    assert block, "README has a python example"
    exec(compile(block.group(1), "README.md", "exec"), {})


def _subcommand_parsers():
    import argparse

    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def test_every_option_has_a_description_and_shows_its_default():
    """Each option of each subcommand has a one-line help; an option with a default value says
    it (argparse's %(default)s or an explicit 'default ...' in the text)."""
    import argparse

    for name, p in _subcommand_parsers().items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            opt = f"{name} {a.option_strings or a.dest}"
            assert a.help and a.help.strip(), f"{opt}: no help text"
            flag = isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction))
            if not flag and not a.required and a.default is not None:
                assert "default" in a.help, f"{opt}: help does not show the default"


def test_help_names_units_and_choices(capsys):
    texts = {}
    for name in ("table", "solve", "sweep-roughness", "walk", "reproduce", "step"):
        with pytest.raises(SystemExit):
            main([name, "--help"])
        texts[name] = " ".join(capsys.readouterr().out.split())
    assert "Table 5.1" in texts["table"] and "resumes per chunk" in texts["table"]
    assert "[m]" in texts["sweep-roughness"] and "0.00375" in texts["sweep-roughness"]
    assert "[km]" in texts["walk"] and "[s]" in texts["walk"]
    for exp in ("ch3_genetic", "ch4_heuristic", "ch5_robustness", "ch6_walking"):
        assert exp in texts["reproduce"]
    assert "[N·s]" in texts["step"] and "[deg]" in texts["step"]


def test_user_errors_are_one_line_without_traceback(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["step", "--json", str(blocker / "out.json")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--json" in err and "Traceback" not in err
    assert blocker.read_text() == "x"


def test_cli_interpolation_choices_are_the_library_rules_without_multilinear():
    # the parser spells them out (it must not import jax); they must not drift apart
    from compassgait.commands import INTERPOLATIONS
    from compassgait.mdp.interpolation import RULES

    assert set(INTERPOLATIONS) == set(RULES) - {"multilinear"}
