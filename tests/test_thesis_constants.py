"""The printed constants in compassgait/thesis.py against the thesis text itself.

The constants are used both as inputs and as expected values elsewhere, so a transcription
error would pass every other test. Here each is parsed from the seed's text (Tables 3.1,
3.2, 4.1, 4.2, 4.3, 5.1, 6.1, 6.2 and the Fig. 4.12 profile as printed in the appendix code)
and compared exactly (the printed decimals are the values; no arithmetic is involved, so
equality to 1e-12 is the right bar). The text is read from ``tests/data/
thesis_tables_excerpt.txt``, verbatim line ranges of ``shared/seed/thesis.txt`` (so the test
does not depend on the checkout's neighbours); when the seed is present, the excerpt is first
checked to be verbatim.
"""

import re
from pathlib import Path

import numpy as np
import pytest

from compassgait import thesis

SEED = Path(__file__).resolve().parents[2] / "shared" / "seed" / "thesis.txt"
EXCERPT = Path(__file__).parent / "data" / "thesis_tables_excerpt.txt"
NUM = re.compile(r"-?\d+(?:\.\d+)?")
HEADER = re.compile(r"^## shared/seed/thesis.txt lines (\d+)-(\d+) \(verbatim\)$")


@pytest.fixture(scope="module")
def lines():
    return EXCERPT.read_text(encoding="utf-8").splitlines()


def test_excerpt_is_verbatim(lines):
    blocks, cur = [], None
    for line in lines:
        m = HEADER.match(line)
        if m:
            cur = (int(m.group(1)), int(m.group(2)), [])
            blocks.append(cur)
        else:
            cur[2].append(line)
    assert len(blocks) >= 10
    for a, b, body in blocks:
        assert len(body) == b - a + 1
    if SEED.is_file():  # the seed sits beside the repository in the project's workspace
        seed = SEED.read_text(encoding="utf-8").splitlines()
        for a, b, body in blocks:
            assert seed[a - 1:b] == body, f"excerpt lines {a}-{b} differ from the seed"


def _before(lines, caption, n):
    """The n non-empty lines just above the first line starting with ``caption``."""
    idx = next(i for i, line in enumerate(lines) if line.startswith(caption))
    rows = [line for line in lines[max(0, idx - 3 * n - 5):idx] if line.strip()]
    return rows[-n:]


def _row(rows, label):
    """Numbers in the tab-separated fields after the label (units and text dropped)."""
    line = next(r for r in rows if r.startswith(label))
    fields = line.split("\t")[1:]
    return [float(m) for f in fields for m in NUM.findall(f.replace("°", ""))]


def _matlab(vec):
    """Expand a MATLAB vector like '[-0.1, -0.03:0.005:0.03, 0.1]'."""
    out = []
    for tok in vec.strip().strip("[]").split(","):
        parts = [float(p) for p in tok.strip().split(":")]
        if len(parts) == 1:
            out.append(parts[0])
        else:
            a, b, c = parts
            n = int(np.floor((c - a) / b + 1e-9)) + 1
            out.extend(a + b * np.arange(n))
    return np.array(out)


def _eq(got, expected):
    np.testing.assert_allclose(np.asarray(got, float), np.asarray(expected, float), rtol=0,
                               atol=1e-12)


def test_table_3_1_ga_parameters(lines):
    rows = _before(lines, "Table 3.1:", 8)
    keys = ("impulse", "kp", "kd")
    _eq(_row(rows, "Mutation Rate"), [thesis.GA_MUTATION_STD[k] for k in keys])
    _eq(_row(rows, "Initial Value"), [thesis.GA_INITIAL[k] for k in keys])
    _eq(_row(rows, "Minimum Value"), [thesis.GA_BOUNDS[k][0] for k in keys])
    _eq(_row(rows, "Maximum Value"), [thesis.GA_BOUNDS[k][1] for k in keys])
    assert _row(rows, "Number of Surviving Parents") == [1.0, thesis.GA_OFFSPRING]


def test_table_3_2_ga_state_box(lines):
    rows = _before(lines, "Table 3.2:", 6)
    box = thesis.GA_STATE_BOX_THESIS_UNITS
    for label, key in (("X1:", "x1_m"), ("X2:", "x2_m"), ("X3:", "x3_degps"),
                       ("X4:", "x4_degps")):
        _eq(_row(rows, label), box[key])
    _eq(_row(rows, "$\\alpha_{des}$"), [box["alpha_des_deg"]] * 2)
    _eq(_row(rows, "$\\delta$"), [box["terrain_m"]] * 2)


@pytest.mark.parametrize("caption,table", [("Table 4.1:", thesis.TABLE_4_1),
                                           ("Table 4.3:", thesis.TABLE_4_3),
                                           ("Table 6.1:", thesis.TABLE_6_1)])
def test_single_state_tables(lines, caption, table):
    rows = _before(lines, caption, 6)
    state = [_row(rows, f"$X_{i}$")[0] for i in range(1, 5)]
    _eq(state, table["state"])
    _eq(_row(rows, "$\\alpha_{des}$"), [table["alpha_des_deg"]])
    _eq(_row(rows, "$\\delta$"), [table["terrain_m"]])


def test_table_6_1_is_the_walk_start_state(lines):
    _eq(thesis.WALK_START_STATE, thesis.TABLE_6_1["state"])


def test_table_4_2_deltas_and_start(lines):
    rows = _before(lines, "Table 4.2:", 8)
    deltas = [float(m) for m in NUM.findall(rows[rows.index(
        next(r for r in rows if r.startswith("Impulse Magnitude"))) + 1])]
    # one delta per quantity, applied to both of its bounds
    _eq(np.repeat(deltas, 2), thesis.TABLE_4_2_DELTAS)
    _eq([float(m) for m in NUM.findall(rows[-1])], thesis.TABLE_4_2_START_BOUNDS)


def test_table_6_2_bounds(lines):
    rows = _before(lines, "Table 6.2:", 1)
    _eq([float(m) for m in NUM.findall(rows[0])], thesis.TABLE_6_2_BOUNDS)
    # the appendix code carries the same six numbers
    code = next(line for line in lines if line.startswith("heuristic_parameters = ["))
    _eq([float(m) for m in NUM.findall(code)], thesis.TABLE_6_2_BOUNDS)


def test_table_5_1_discretisation(lines):
    rows = _before(lines, "Table 5.1:", 6)

    def vec(label):
        line = next(r for r in rows if r.startswith(label))
        fields = line.split("\t")
        return int(fields[2]), _matlab(fields[3])

    for label, axis in (("$X_1$", thesis.GRID_X1_M), ("$X_2$", thesis.GRID_X2_M),
                        ("$X_3$", thesis.GRID_X3_DEGPS), ("$X_4$", thesis.GRID_X4_DEGPS),
                        ("$\\delta$", thesis.TERRAIN_HEIGHTS_M)):
        n, values = vec(label)
        assert n == len(axis) == values.size, label
        _eq(values, axis)
    # Step sizes: '[15:2.78:40]' prints 9 elements from 15 towards 40; thesis.py documents
    # the 2.78 as a typo for linspace(15, 40, 9) (spacing 3.125): same count and endpoints.
    n, values = vec("$\\alpha_{des}$")
    assert n == values.size == len(thesis.STEP_SIZES_DEG) == 9
    line = next(r for r in rows if r.startswith("$\\alpha_{des}$"))
    start, _, stop = (float(p) for p in line.split("\t")[3].strip("[]").split(":"))
    _eq([thesis.STEP_SIZES_DEG[0], thesis.STEP_SIZES_DEG[-1]], [start, stop])


def _code_numbers(lines, start_line, count):
    """The first ``count`` 9-decimal numbers after each appendix line starting with
    ``start_line`` (the OCR sometimes glues two numbers together, e.g. '1.4860954571.0457')."""
    found = []
    for i, line in enumerate(lines):
        if line.startswith(start_line):
            text = " ".join(lines[i:i + 5]).split("=", 1)[1]
            found.append([float(m) for m in re.findall(r"\d\.\d{9}", text)][:count])
    return found


def test_fig_4_12_ramped_profile(lines):
    # Both printed copies of the appendix's root schedules (KP and KD, per degree).
    kp = _code_numbers(lines, "root_gain_schedule = 1.0.*[", 10)
    kd = _code_numbers(lines, "root_ratio_schedule = [", 10)
    assert len(kp) >= 2 and len(kd) >= 2
    for v in kp:
        _eq(v, thesis.RAMPED_KP_PER_DEG)
    for v in kd:
        _eq(v, thesis.RAMPED_KD_PER_DEG)
    bounds = next(line for line in lines if line.startswith("root_angle_ratio_vec = ["))
    i = lines.index(bounds)
    _eq([float(m) for m in NUM.findall(" ".join(lines[i:i + 2]).split("=", 1)[1])],
        thesis.SECTOR_BOUNDS)


def test_chapter_5_6_scalars(lines):
    text = "\n".join(lines)
    assert "a discount factor of 0.9 was chosen" in text and thesis.GAMMA == 0.9
    weights = re.search(r"SUSTAINED_WALK_TRADEOFF_WEIGHTS = \[([^\]]*)\]", text).group(1)
    _eq([float(v) for v in weights.split()], thesis.TRADEOFF_WEIGHTS)
    assert "terrain_sigma = 0.01;" in text and thesis.WALK_SIGMA_M == 0.01
    assert "between 0.00375 and 0.0125 m" in text
    _eq(thesis.ROUGHNESS_SWEEP_M, [0.00375, 0.0125])
    assert "(0.0, 0.2, 0.4, 0.6, 0.8, 1.0)" in text
    _eq(thesis.HEURISTIC_WEIGHTS, [0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
