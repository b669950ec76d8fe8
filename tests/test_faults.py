"""Fault suite (issue 14): bad input fails fast, loudly and harmlessly.

For each class of fault: garbage values (CLI options, experiment ``--set`` overrides, library
inputs), file errors (unwritable, missing, blocked output paths; missing inputs) and stale
partial builds, every case asserts a non-zero exit with ONE line on stderr naming the option
(or a ``ValueError`` naming the field), no traceback, and that no earlier result file was
changed or created. A hypothesis test throws random (mostly bad) inputs at ``ModelParams``,
``Action``, ``step``, ``terrain`` and ``Grid`` and asserts a ``ValueError`` or a finite,
physical outcome.

The CLI cases call :func:`compassgait.cli.main` in-process (no subprocess: importing JAX costs
seconds). Every CLI case here fails before any simulation, so the suite stays fast.
"""

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import compassgait as cg
from compassgait import terrain, thesis
from compassgait.cli import main
from compassgait.control.action import Action
from compassgait.experiment import (
    CONFIG_RULES,
    apply_overrides,
    resolve_config,
    validate_config,
)
from compassgait.io import atomic_savez, check_output_path, write_json
from compassgait.mdp import Grid
from compassgait.model.params import ModelParams

SENTINEL = '{"earlier": "result"}\n'


def _unwritable_dir(tmp_path: Path) -> Path:
    """A folder in which no file can be created, also for root (who ignores mode bits)."""
    if os.geteuid() != 0:
        d = tmp_path / "readonly"
        d.mkdir()
        d.chmod(0o500)
        return d
    return Path("/proc/compassgait-no-such-dir")  # /proc takes no new files, even from root


def _one_line_error(capsys, *needles: str) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert "Traceback" not in cap.err + cap.out
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
    return err


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture
def earlier(tmp_path):
    """An earlier run's results folder; tests assert it is byte-identical afterwards."""
    d = tmp_path / "earlier"
    d.mkdir()
    for name in ("summary.json", "config.json", "step.json", "solve.json"):
        (d / name).write_text(SENTINEL)
    return d


# --- Garbage values: rejected before any work, one line naming the option --------------------

BAD_VALUES = [
    (["step", "--impulse", "-5"], "--impulse"),
    (["step", "--impulse", "nan"], "--impulse"),
    (["step", "--impulse", "inf"], "--impulse"),
    (["step", "--w", "nan"], "--w"),
    (["step", "--w", "-0.1"], "--w"),
    (["step", "--alpha-des-deg", "0"], "--alpha-des-deg"),
    (["step", "--alpha-des-deg", "190"], "--alpha-des-deg"),
    (["step", "--state", "0", "nan", "-70", "0"], "X2"),
    (["step", "--state", "0", "-0.2", "-70", "0"], "X2"),
    (["solve", "--table", "t.npz", "--cost", "tradeoff", "--weights", "nan", "1", "1"],
     "--weights"),
    (["solve", "--table", "t.npz", "--cost", "tradeoff", "--weights", "1", "-1", "1"],
     "--weights"),
    (["solve", "--table", "t.npz", "--weights", "1", "1", "1"], "--weights"),
    (["solve", "--table", "t.npz", "--sigma", "0"], "--sigma"),
    (["solve", "--table", "t.npz", "--sigma", "-0.01"], "--sigma"),
    (["solve", "--table", "t.npz", "--gamma", "1"], "--gamma"),
    (["solve", "--table", "t.npz", "--gamma", "nan"], "--gamma"),
    (["solve", "--table", "t.npz", "--tol", "0"], "--tol"),
    (["solve", "--table", "t.npz", "--chain-lookup", "successor"], "--chain-lookup"),
    (["sweep-roughness", "--table", "t.npz", "--sigmas", "0.01", "-0.01"], "--sigmas"),
    (["sweep-roughness", "--table", "t.npz", "--sigmas", "nan"], "--sigmas"),
    (["sweep-roughness", "--table", "t.npz", "--gamma", "0"], "--gamma"),
    (["table", "--out", "t.npz", "--stride", "0"], "--stride"),
    (["table", "--out", "t.npz", "--stride", "30"], "--stride"),
    (["table", "--out", "t.npz", "--chunk-size", "0"], "--chunk-size"),
    (["table", "--out", "t.npz", "--max-step-time", "-1"], "--max-step-time"),
    (["table", "--out", "t.npz", "--max-step-time", "nan"], "--max-step-time"),
    (["walk", "--km", "-1"], "--km"),
    (["walk", "--km", "nan"], "--km"),
    (["walk", "--walkers", "0"], "--walkers"),
    (["walk", "--chain-walkers", "0"], "--chain-walkers"),
    (["walk", "--max-steps", "0"], "--max-steps"),
    (["walk", "--chain-lookup", "successor"], "--chain-lookup"),
    (["walk", "--end-rate", "--off-grid", "nearest"], "--end-rate"),
    (["walk", "--end-rate", "--walkers", "1"], "--end-rate"),
    (["walk", "--mesh-radius", "0"], "--mesh-radius"),
    (["walk", "--mesh-radius", "nan"], "--mesh-radius"),
    (["walk", "--mesh-radius", "0.5", "--off-grid", "nearest"], "--mesh-radius"),
    (["walk", "--sigma", "-0.01"], "--sigma"),
    (["walk", "--weights", "nan", "1", "1"], "--weights"),
    (["walk", "--stride", "0"], "--stride"),
    (["walk", "--stride", "1", "2"], "--stride"),
    (["walk", "--stride", "3", "3", "3", "40"], "--stride"),
    (["walk", "--fine-weights", "1"], "--fine-weights"),
    (["walk", "--seed", "-1"], "--seed"),
    (["walk", "--max-step-time", "0"], "--max-step-time"),
    (["animate", "--steps", "0"], "--steps"),
    (["animate", "--fps", "0"], "--fps"),
]


@pytest.mark.parametrize(("argv", "option"), BAD_VALUES, ids=lambda v: " ".join(v)
                         if isinstance(v, list) else v)
def test_bad_option_values_fail_before_work(argv, option, tmp_path, monkeypatch, capsys,
                                            earlier):
    monkeypatch.chdir(tmp_path)
    argv = [a.replace("t.npz", str(tmp_path / "t.npz")) for a in argv]
    table = tmp_path / "walk_table.npz"
    if argv[0] in ("walk", "animate"):
        argv += ["--table", str(table)]
    if argv[0] in ("step", "solve"):
        argv += ["--json", str(earlier / f"{argv[0]}.json")]
    before = _snapshot(earlier)
    assert main(argv) == 2
    _one_line_error(capsys, option)
    # Nothing was built or written: no table, no partial-build folder, earlier results intact.
    assert not (tmp_path / "t.npz").exists() and not (tmp_path / "t.parts").exists()
    assert not table.exists() and not table.with_suffix(".parts").exists()
    assert not (tmp_path / "results").exists()
    assert _snapshot(earlier) == before


def test_walk_on_a_stale_table_names_cli_options_not_python_keywords(tmp_path, capsys):
    """A cached --table built from other inputs: the fix named is --overwrite, not
    ``overwrite=True`` (an option ``walk`` does not have), and the table is left alone."""
    table = tmp_path / "table.npz"
    table.write_bytes(b"not really a table")
    write_json(table.with_suffix(".json"), {"spec_hash": "0" * 64, "data_hash": "0" * 64,
                                            "spec": {"grid": {}}})
    before = _snapshot(tmp_path)
    assert main(["walk", "--table", str(table)]) == 2
    err = _one_line_error(capsys, "--table", "--overwrite")
    assert "overwrite=True" not in err
    assert _snapshot(tmp_path) == before


def test_reproduce_only_lists_the_experiment_names(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--only", "ch9_flying"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "ch5_robustness" in err and "Traceback" not in err


# --- File errors: checked up front, before the computation ------------------------------------

def _output_cases(tmp_path: Path):
    blocker = tmp_path / "a_file"
    blocker.write_text("I am a file\n")
    folder = tmp_path / "a_folder"
    folder.mkdir()
    ro = _unwritable_dir(tmp_path)
    return {
        "parent is a file": (blocker / "out.json", "is a file"),
        "grandparent is a file": (blocker / "sub" / "out.json", "is a file"),
        "path is a folder": (folder, "is a folder"),
        "unwritable folder": (ro / "out.json", "cannot write"),
    }


OUTPUT_OPTIONS = [
    (["step"], "--json", ".json"),
    (["solve", "--table", "TABLE"], "--json", ".json"),
    (["sweep-roughness", "--table", "TABLE"], "--json", ".json"),
    (["sweep-roughness", "--table", "TABLE"], "--figure", ".png"),
    (["table"], "--out", ".npz"),
    (["walk", "--table", "WT"], "--json", ".json"),
    (["walk", "--table", "WT"], "--figure", ".png"),
    (["animate", "--table", "WT"], "--out", ".gif"),
    (["animate", "--table", "WT"], "--plot", ".png"),
    (["walk"], "--table", ".npz"),
]


@pytest.mark.parametrize("case", ["parent is a file", "grandparent is a file",
                                  "path is a folder", "unwritable folder"])
@pytest.mark.parametrize(("argv", "option", "suffix"), OUTPUT_OPTIONS,
                         ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_bad_output_paths_fail_up_front(argv, option, suffix, case, tmp_path, monkeypatch,
                                        capsys):
    monkeypatch.chdir(tmp_path)
    table = tmp_path / "t.npz"
    table.write_bytes(b"placeholder: never read, the output check comes first")
    path, reason = _output_cases(tmp_path)[case]
    if path.suffix:
        path = path.with_suffix(suffix)
    argv = [str(table) if a == "TABLE" else str(tmp_path / "wt.npz") if a == "WT" else a
            for a in argv]
    before = _snapshot(tmp_path)
    assert main([*argv, option, str(path)]) == 2
    _one_line_error(capsys, option, reason)
    assert _snapshot(tmp_path) == before
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("case", ["parent is a file", "unwritable folder"])
def test_reproduce_out_checked_up_front(case, tmp_path, capsys):
    path, reason = _output_cases(tmp_path)[case]
    before = _snapshot(tmp_path)
    assert main(["reproduce", "--out", str(path.parent / "rep")]) == 2
    _one_line_error(capsys, "--out", reason)
    assert _snapshot(tmp_path) == before


def test_reproduce_out_that_is_a_file(tmp_path, capsys, earlier):
    before = _snapshot(earlier)
    assert main(["reproduce", "--out", str(earlier / "summary.json")]) == 2
    _one_line_error(capsys, "--out", "not a folder")
    assert _snapshot(earlier) == before


@pytest.mark.parametrize("command", ["solve", "sweep-roughness"])
@pytest.mark.parametrize(("name", "reason"), [("missing.npz", "not found"),
                                              ("table.json", "ending in .npz"),
                                              ("a_folder.npz", "not found")])
def test_missing_or_wrong_table_input(command, name, reason, tmp_path, capsys):
    (tmp_path / "a_folder.npz").mkdir()
    (tmp_path / "table.json").write_text("{}")
    assert main([command, "--table", str(tmp_path / name)]) == 2
    err = _one_line_error(capsys, "--table", name, reason)
    if name == "missing.npz":
        assert "missing.json" not in err  # the .npz is what is missing, not its metadata


def test_load_table_reports_the_missing_npz(tmp_path):
    with pytest.raises(ValueError, match=r"missing\.npz not found"):
        cg.load_table(tmp_path / "missing.npz")
    # Only the metadata present: still the .npz that is named.
    write_json(tmp_path / "only_meta.json", {"spec_hash": "x", "data_hash": "y"})
    with pytest.raises(ValueError, match=r"only_meta\.npz not found"):
        cg.load_table(tmp_path / "only_meta.npz")


def test_check_output_path_unit(tmp_path):
    assert check_output_path(tmp_path / "new" / "deeper" / "x.json", "--x") == (
        tmp_path / "new" / "deeper" / "x.json")
    assert not (tmp_path / "new").exists()  # checking creates nothing
    with pytest.raises(ValueError, match=r"--x .*must end in \.npz"):
        check_output_path(tmp_path / "x.json", "--x", suffix=".npz")
    with pytest.raises(ValueError, match="empty path"):
        check_output_path("", "--x")
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        check_output_path(f, "--out", directory=True)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_outputs_respect_the_umask(umask, tmp_path):
    old = os.umask(umask)
    try:
        p = write_json(tmp_path / "a.json", {"x": 1})
        q = atomic_savez(tmp_path / "b.npz", x=np.zeros(2))
    finally:
        os.umask(old)
    for f in (p, q):
        assert (os.stat(f).st_mode & 0o777) == (0o666 & ~umask)


# --- Stale partial builds ---------------------------------------------------------------------

def test_table_overwrite_clears_a_stale_parts_folder(tmp_path, capsys, monkeypatch):
    """``table --overwrite`` discards a stale partial build instead of refusing (or resuming
    it). The chunk simulation is replaced by a stub that marks every pair with distance 1.0
    (this test is about the cache bookkeeping; the builder's physics has its own tests), and
    the stale chunk holds distance 7.0, so a resumed stale chunk would show."""
    import sys

    from compassgait.mdp.table import ARRAY_FIELDS

    builder = sys.modules[cg.mdp.build_table.__module__]

    def stub_chunk(params, heights, actions, states, a_idx, grid=None, *, devices):
        n, k = states.shape[0], heights.shape[0]
        return {"next_index": np.zeros((n, k), np.int32), "distance": np.ones((n, k)),
                "duration": np.ones((n, k)), "energy": np.ones((n, k)),
                "fallen": np.ones((n, k), bool), "status": np.ones((n, k), np.int8)}

    monkeypatch.setattr(builder, "simulate_chunk", stub_chunk)
    out = tmp_path / "t.npz"
    parts = tmp_path / "t.parts"
    parts.mkdir()
    (parts / "manifest.json").write_text(json.dumps({"spec_hash": "stale", "chunk_size": 4096,
                                                     "n_chunks": 1, "n_pairs": 216}))
    k = len(thesis.TERRAIN_HEIGHTS_M)
    np.savez(parts / "chunk_000000.npz", **{
        n: (np.full((216, k), 7.0) if n != "next_index" else np.ones((216, k), np.int32))
        if n != "fallen" else np.zeros((216, k), bool) for n in ARRAY_FIELDS})
    argv = ["table", "--out", str(out), "--stride", "8", "--max-step-time", "0.3",
            "--chunk-size", "4096"]
    before = _snapshot(tmp_path)
    # Without --overwrite: refused before any simulation, the stale folder untouched.
    assert main(argv) == 2
    _one_line_error(capsys, "partial build")
    assert _snapshot(tmp_path) == before and not out.exists()
    # With --overwrite: the stale chunks are discarded, never resumed.
    assert main([*argv, "--overwrite"]) == 0
    tab = cg.load_table(out)
    assert tab.next_index.shape == (tab.grid.n_states, 9, k) and not parts.exists()
    assert np.all(np.asarray(tab.distance)[1:] == 1.0)


# --- Experiments' --set: typed, range-checked, one line, before any work ---------------------

CFG = {"grid_stride": 1, "tol": 1e-10, "name": "x", "flag": False, "path": None,
       "sigmas": {"start": 0.00375, "stop": 0.0125, "num": 12}, "weights": [1.0, 1.25],
       "strides": [1, 1], "rules": ["nearest", "simplex"]}


@pytest.mark.parametrize(("override", "match"), [
    ("grid_stride=2.7", "expected an integer"),
    ("grid_stride=True", "expected an integer"),
    ("grid_stride=abc", "expected an integer"),
    ("tol=abc", "expected a number"),
    ("flag=1", "expected true/false"),
    ("sigmas=3", "is a section"),
    ("weights=1.0", "expected a list"),
    ("weights=[1.0, 'a']", r"weights\[1\]"),
    ("strides=[1, 2.5]", r"strides\[1\].*integer"),
    ("rules=['simplex', 3]", "expected a list"),
    ("nokey=1", "unknown key"),
    ("sigmas.nokey=1", "unknown key"),
    ("nosection.start=1", "unknown section"),
    ("grid_stride", "expected key=value"),
])
def test_set_type_errors(override, match):
    with pytest.raises((ValueError, KeyError), match=match):
        apply_overrides(CFG, [override])


def test_set_values_that_are_accepted():
    cfg = apply_overrides(CFG, ["grid_stride=2.0", "tol=1", "name=1e3", "path=a/b.json",
                                "weights=[0, 2]", "sigmas.num=3"])
    assert cfg["grid_stride"] == 2 and isinstance(cfg["grid_stride"], int)
    assert cfg["tol"] == 1.0 and isinstance(cfg["tol"], float)
    assert cfg["name"] == "1e3" and cfg["path"] == "a/b.json"  # strings stay strings
    assert cfg["weights"] == [0.0, 2.0] and cfg["sigmas"]["num"] == 3
    # a list of strings is the strings themselves (was: each item's repr, quotes and all)
    assert apply_overrides(CFG, ['rules=["simplex", "nearest"]'])["rules"] == [
        "simplex", "nearest"]
    assert CFG["grid_stride"] == 1  # the default dict is not modified


@pytest.mark.parametrize(("override", "key"), [
    ("sigmas.start=-0.01", "sigmas.start"),
    ("sigmas.start=0", "sigmas.start"),
    ("sigmas.start=nan", "sigmas.start"),
    ("sigmas.stop=0.001", "sigmas.stop"),  # below start
    ("walk.n_walkers=-5", "walk.n_walkers"),
    ("walk.n_walkers=0", "walk.n_walkers"),
    ("gamma=1.5", "gamma"),
    ("grid_stride=0", "grid_stride"),
    ("grid_stride=2.7", "grid_stride"),
    ("async.n_steps=-1", "async.n_steps"),
    ("max_step_time_s=inf", "max_step_time_s"),
    ("chunk_size=0", "chunk_size"),
])
def test_ch5_set_errors_exit_before_work(override, key, tmp_path, capsys, earlier):
    """The real ch5 experiment: a bad --set exits 2 with one line before anything runs, and
    the earlier results in the output folder are unchanged."""
    from compassgait.reproduce import load_main

    ch5 = load_main("ch5_robustness")
    before = _snapshot(earlier)
    with pytest.raises(SystemExit) as exc:
        ch5(["--quick", "--out", str(earlier), "--set", override])
    assert exc.value.code == 2
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    last = cap.err.strip().splitlines()[-1]  # argparse: usage line(s), then one error line
    assert key in last and "error:" in last
    assert _snapshot(earlier) == before
    assert not (earlier / "table.npz").exists()


def test_experiment_script_set_error_is_one_line_in_a_real_process(tmp_path, earlier):
    """The top-level script as a user runs it: exit code 2, usage + one error line, no
    traceback, nothing written (a real process is the point: exit code and stderr)."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    before = _snapshot(earlier)
    r = subprocess.run([sys.executable, str(root / "experiments" / "ch5_robustness.py"),
                        "--out", str(earlier), "--set", "grid_stride=2.7"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("ch5_robustness: error: --set "
                                                         "grid_stride=2.7")
    assert _snapshot(earlier) == before


@pytest.mark.parametrize(("name", "override", "key"), [
    ("ch3_genetic", "n_seeds=0", "n_seeds"),
    ("ch3_genetic", "max_generations=2.5", "max_generations"),
    ("ch3_genetic", "ratio_min=-1", "ratio_min"),
    ("ch4_heuristic", "second_ga.n_seeds=0", "second_ga.n_seeds"),
    ("ch4_heuristic", "window=0", "window"),
    ("ch6_walking", "grid_stride=[1, 1, 1, 2.5]", "grid_stride[3]"),
    ("ch6_walking", "heuristic_weights=[0.0, 1.5]", "heuristic_weights[1]"),
    ("ch6_walking", "km_m=-1", "km_m"),
    ("ch6_walking", "weights=[1.0, nan, 0.0]", "weights"),
    ("ch6_walking", "closed_loop.n_walkers=0", "closed_loop.n_walkers"),
    ("fidelity_step", "state_thesis_units=[0.0, nan, -70.0, 0.0]", "state_thesis_units[1]"),
    ("fidelity_step", "w=1.5", "w"),
])
def test_other_experiments_validate_their_config(name, override, key, tmp_path):
    """The experiments' real CONFIG/QUICK (modules of the compassgait.experiments package)."""
    import importlib

    mod = importlib.import_module(f"compassgait.experiments.{name}")
    config, quick = mod.CONFIG, mod.QUICK
    with pytest.raises((ValueError, KeyError), match=key.replace("[", r"\[").replace("]", r"\]")):
        resolve_config(name, config, quick, True, [override], str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", sorted(CONFIG_RULES))
def test_config_rules_name_real_entries(name):
    """A rule for a key the experiment no longer has would silently check nothing (e.g. after a
    rename); every rule must name an entry of the experiment's CONFIG."""
    import importlib

    from compassgait.experiment import _MISSING, _get

    config = importlib.import_module(f"compassgait.experiments.{name}").CONFIG
    stale = [k for k in CONFIG_RULES[name] if k != "__check__" and _get(config, k) is _MISSING]
    assert not stale, f"{name}: rules for missing entries {stale}"


def test_validate_config_skips_none_and_checks_lists():
    rules = {"a": {"lo": 1, "integer": True}, "b.c": {"lo": 0.0, "lo_open": True}}
    validate_config({"a": None, "b": {"c": [0.1, 0.2]}}, rules)
    with pytest.raises(ValueError, match=r"--set b\.c\[1\]=0\.0"):
        validate_config({"a": 1, "b": {"c": [0.1, 0.0]}}, rules)


# --- Library inputs: a named ValueError (or failure as data under tracing) --------------------

@pytest.mark.parametrize(("field", "kwargs"), [
    ("sector_bounds", dict(sector_bounds=[-1.0, np.nan, 1.0])),
    ("sector_bounds", dict(sector_bounds=[-np.inf, 0.0, 1.0])),
    ("sector_bounds", dict(sector_bounds=[-1.0, 0.0, np.inf])),
    ("sector_bounds", dict(sector_bounds=[0.5, 0.0, 1.0])),
    ("impulse", dict(impulse=-5.0)),
    ("impulse", dict(impulse=np.nan)),
    ("alpha_des", dict(alpha_des=0.0)),
    ("alpha_des", dict(alpha_des=4.0)),
    ("kp", dict(kp=[1.0, np.nan, 1.0, 1.0])),
    ("kd", dict(kd=[1.0, 1.0])),
])
def test_action_rejects(field, kwargs):
    base = dict(alpha_des=0.5, impulse=2.0, kp=[1.0] * 4, kd=[0.1] * 4,
                sector_bounds=[-1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=f"Action.{field}"):
        Action(**{**base, **kwargs})


def test_step_rejects_duplicate_heights():
    x = thesis.state_si(thesis.TABLE_6_1["state"])
    action = Action.robustness_pd(np.deg2rad(27.5))
    with pytest.raises(ValueError, match="heights"):
        cg.step(ModelParams(max_step_time=0.5), x, action, np.array([0.01, 0.0, 0.01]))


def test_traced_negative_sigma_is_not_a_distribution():
    h = terrain.thesis_heights()
    with pytest.raises(ValueError, match="sigma"):
        terrain.gaussian(-0.01)
    f = jax.jit(jax.vmap(lambda s: terrain.gaussian_probs(s, h)))
    p = np.asarray(f(jnp.array([0.01, -0.01, 0.0, np.nan, np.inf])))
    assert np.all(np.isfinite(p))  # failure is data: no NaN
    # The valid sigma sums to 1 (renormalised float64: a few ulp); the others to exactly 0.
    assert abs(p[0].sum() - 1.0) < 1e-12 and np.all(p[1:] == 0.0)
    ok = np.asarray(jax.jit(terrain.valid_sigma)(jnp.array([0.01, -0.01, 0.0, np.nan])))
    assert ok.tolist() == [True, False, False, False]


@pytest.mark.parametrize("shape", [(), (3,), (5,), (2, 3), (4, 2)])
def test_grid_bin_wrong_shape(shape):
    g = Grid.thesis()
    with pytest.raises(ValueError, match=r"Grid\.bin"):
        g.bin(np.zeros(shape))
    with pytest.raises(ValueError, match=r"Grid\.bin"):
        jax.jit(lambda x: g.bin(x))(jnp.zeros(shape))


@pytest.mark.parametrize(("field", "value"), [("leg_mass", -1.0), ("hip_mass", np.nan),
                                              ("leg_length", 0.0), ("leg_com", 1.5),
                                              ("gravity", np.inf), ("slope", 1.0),
                                              ("dt", 0.0), ("max_step_time", -1.0),
                                              ("scuff_clearance", -0.1)])
def test_model_params_reject(field, value):
    with pytest.raises(ValueError, match=f"ModelParams.{field}"):
        ModelParams(**{field: value})


# --- Randomised: ValueError, or a finite physical outcome ------------------------------------

HEIGHTS = np.array([0.01, 0.0, -0.01])
STEP_PARAMS = dict(max_step_time=0.6)  # static fields fixed: one compilation for all examples
finite_or_not = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([np.nan, np.inf, -np.inf]))


def _mostly(good, *bad):
    """Mostly values from ``good``, sometimes one of the ``bad`` ones."""
    return st.one_of(good, good, good, st.sampled_from(bad))


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(x1=_mostly(st.floats(-0.1, 0.1), np.nan, 5.0),
       x2=_mostly(st.floats(0.2, 0.8), np.nan, -0.1, 0.0, 2.5),
       x3_degps=_mostly(st.floats(-150.0, 0.0), np.inf, 1e6),
       x4_degps=_mostly(st.floats(-60.0, 60.0), -np.inf, -1e5),
       alpha_deg=_mostly(st.floats(15.0, 40.0), 0.0, -5.0, 200.0, np.nan),
       impulse=_mostly(st.floats(0.0, 5.0), -2.0, np.nan, 1e4),
       kp_scale=st.sampled_from([0.0, 1.0, 10.0, 1e6]),
       leg_mass=st.sampled_from([1e-4, 2.0, 50.0, -1.0]),
       leg_com=_mostly(st.floats(0.05, 0.95), 0.0, 1.2, np.nan))
# The reproduced cases: Table 6.1 with KP x 1e6, and leg masses of 1e-4 kg.
@example(x1=0.0, x2=0.46, x3_degps=-70.0, x4_degps=0.0, alpha_deg=27.5, impulse=2.0,
         kp_scale=1e6, leg_mass=2.0, leg_com=0.5)
@example(x1=0.0, x2=0.46, x3_degps=-70.0, x4_degps=0.0, alpha_deg=27.5, impulse=2.0,
         kp_scale=1.0, leg_mass=1e-4, leg_com=0.5)
@example(x1=0.0, x2=0.46, x3_degps=-70.0, x4_degps=0.0, alpha_deg=27.5, impulse=2.0,
         kp_scale=1.0, leg_mass=2.0, leg_com=0.5)
def test_random_bad_inputs_raise_or_give_a_physical_outcome(x1, x2, x3_degps, x4_degps,
                                                            alpha_deg, impulse, kp_scale,
                                                            leg_mass, leg_com):
    try:
        params = ModelParams(leg_mass=leg_mass, leg_com=leg_com, **STEP_PARAMS)
        action = Action.ramped(np.deg2rad(alpha_deg), impulse, kp_scale=kp_scale)
        x = thesis.state_si([x1, x2, x3_degps, x4_degps])
        out = cg.step(params, x, action, HEIGHTS)
    except ValueError as exc:
        assert str(exc)  # a named, non-empty message
        return
    fallen = np.asarray(out.fallen)
    for name in ("next_state", "distance", "duration", "energy"):
        assert np.all(np.isfinite(np.asarray(getattr(out, name)))), name
    ok = ~fallen
    # A success is a forward step: positive length, positive time, finite bounded state.
    assert np.all(np.asarray(out.distance)[ok] > 0)
    assert np.all(np.asarray(out.duration)[ok] > 0)
    assert np.all(np.asarray(out.next_state)[ok][:, 1] > 0)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(sigma=finite_or_not, mean=st.floats(-1.0, 1.0),
       # K fixed at 5 for valid shapes (each new K costs seconds of compilation), plus shapes
       # that must be rejected; duplicates and NaN among the values.
       heights=st.one_of(st.lists(st.one_of(st.floats(-0.1, 0.1), st.just(np.nan),
                                            st.just(0.0)), min_size=5, max_size=5),
                         st.sampled_from([[], [[0.0, 0.01]]])))
def test_random_terrain_inputs(sigma, mean, heights):
    try:
        p = np.asarray(terrain.gaussian(sigma, heights, mean=mean))
    except ValueError as exc:
        assert str(exc)
        return
    assert np.all(np.isfinite(p)) and np.all(p >= 0) and abs(p.sum() - 1.0) < 1e-12


@settings(max_examples=60, deadline=None, derandomize=True)
@given(x=st.lists(finite_or_not, min_size=0, max_size=6),
       axis=st.lists(finite_or_not, min_size=0, max_size=4))
def test_random_grid_inputs(x, axis):
    try:
        g = Grid(axis, [0.3, 0.5], [-1.0, 0.0], [0.0, 1.0])
        i = int(g.bin(np.asarray(x, dtype=np.float64)))
    except ValueError as exc:
        assert str(exc)
        return
    assert 0 <= i <= g.n_grid


def test_ch6_appendix_step_sizes_excludes_explicit_step_sizes(tmp_path):
    """The appendix switch replaces the step sizes; both at once is refused before any work."""
    from compassgait.experiments import ch6_walking as ch6

    with pytest.raises(ValueError, match="appendix_step_sizes=True: .*step_sizes_deg must stay"):
        resolve_config("ch6_walking", ch6.CONFIG, ch6.QUICK, True,
                       ["appendix_step_sizes=True", "step_sizes_deg=[25.0]"],
                       str(tmp_path / "a"))
    assert not (tmp_path / "a").exists()
    cfg, _ = resolve_config("ch6_walking", ch6.CONFIG, ch6.QUICK, True,
                            ["appendix_step_sizes=True"], str(tmp_path / "b"))
    assert cfg["appendix_step_sizes"] is True and cfg["step_sizes_deg"] is None
