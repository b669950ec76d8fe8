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
