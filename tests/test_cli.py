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


# --- answering at once: no JAX before the arguments are checked ------------------------------

_NO_JAX_CHILD = r"""
import json, sys
from compassgait.cli import main
cases = json.loads(sys.argv[1])
out = []
for argv in cases:
    sys.argv = ["compassgait", *argv]
    try:
        rc = main()
    except SystemExit as exc:
        rc = exc.code
    out.append(rc)
print(json.dumps({"rc": out, "jax": "jax" in sys.modules,
                  "jaxlib": any(m.startswith("jaxlib") for m in sys.modules)}))
"""

NO_JAX_CASES = [
    (["--help"], 0),
    (["--version"], 0),
    (["step", "--help"], 0),
    (["step", "--w", "1.5"], 2),                      # a value error (the command's check)
    (["step", "--w", "abc"], 2),                      # an argparse type error
    (["table", "--out", "t.npz", "--stride", "0"], 2),
    (["table", "--out", "t.npz", "--stride", "1", "2"], 2),
    (["solve", "--table", "missing.npz"], 2),
    (["sweep-roughness", "--table", "t.npz", "--sigmas", "-1"], 2),
    (["walk", "--km", "0"], 2),
    (["animate", "--fps", "0"], 2),
    (["reproduce", "--quick", "--budget-minutes", "5"], 2),
    (["no-such-command"], 2),
]


def test_help_version_and_argument_errors_do_not_import_jax(tmp_path):
    """The real command line (``main()`` reading sys.argv) answers --help, --version and
    refused arguments before JAX is imported (a behaviour check; the time is measured in
    benchmarks/latency.py)."""
    import subprocess
    import sys

    cases = [argv for argv, _ in NO_JAX_CASES]
    out = subprocess.run([sys.executable, "-c", _NO_JAX_CHILD, json.dumps(cases)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["rc"] == [rc for _, rc in NO_JAX_CASES]
    assert res["jax"] is False and res["jaxlib"] is False
    errors = [ln for ln in out.stderr.splitlines() if "error:" in ln]
    assert len(errors) == sum(rc == 2 for _, rc in NO_JAX_CASES)  # one line per refusal
    assert "Traceback" not in out.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_version_prints_the_package_version(capsys):
    from compassgait import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"compassgait {__version__}"


def test_every_subcommand_has_a_description_and_the_docs_epilog(capsys):
    for name, p in _subcommand_parsers().items():
        assert p.description and len(p.description) > 40, f"{name}: no description"
        assert "docs/" in (p.epilog or ""), f"{name}: no epilog pointing to the docs"
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "docs/" in capsys.readouterr().out


def test_a_bug_shows_its_traceback_a_user_error_one_line(monkeypatch, capsys):
    """A KeyError (or any non-user exception) from inside a command is a bug: it propagates
    (Python prints the traceback, exit code 1); a ValueError stays one line, exit code 2."""
    import compassgait.commands.step as step_cmd

    def buggy(args):
        return {}["missing"]

    monkeypatch.setattr(step_cmd, "run", buggy)
    with pytest.raises(KeyError, match="missing"):
        main(["step"])

    def refused(args):
        raise ValueError("--w: a user error\nspread over lines")

    monkeypatch.setattr(step_cmd, "run", refused)
    assert main(["step"]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == ["compassgait step: error: --w: a user error spread "
                                        "over lines"]


def test_stride_takes_one_or_four_integers_in_table_and_walk(tmp_path):
    from compassgait.commands import check_stride

    assert check_stride([2]) == [2, 2, 2, 2]
    assert check_stride([3, 3, 3, 2]) == [3, 3, 3, 2]
    with pytest.raises(ValueError, match="1 or 4"):
        check_stride([1, 2])
    with pytest.raises(ValueError, match=r"--stride\[X4\].*\[1, 8\]"):  # Table 5.1: 9 X4 values
        check_stride([1, 1, 1, 9])
    for cmd in (["table", "--out", str(tmp_path / "t.npz")], ["walk"]):
        args = build_parser().parse_args([*cmd, "--stride", "2", "2", "2", "1"])
        assert args.stride == [2, 2, 2, 1]
        args.check(args)  # accepted by the command's own check
