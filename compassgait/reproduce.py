"""``compassgait reproduce``: run every experiment (chapters 3-6), then write ``summary.md``.

Each experiment ``experiments/<name>.py`` is called through its ``main(argv)`` with
``--out <DIR>/<name>`` (and ``--quick``). A phase is *complete* when its expected files exist
and ``<DIR>/<name>/.reproduce.json`` records the same arguments; complete phases are skipped,
so an interrupted run is rerun without redoing finished phases (the experiments' own caches —
transition tables, GA chunks, ch6 phases — resume the interrupted one). ``summary.md`` puts
each of the thesis's reported values beside the project's, read from the summary.json files.
"""

from __future__ import annotations

import importlib.util
import json
import time
from collections.abc import Callable
from pathlib import Path

EXPERIMENTS = ("ch3_genetic", "ch4_heuristic", "ch5_robustness", "ch6_walking")
"""Run order (ch4 reads ch3's GA points, ch6 reads ch4's Table 6.1 descent)."""
EXPECTED_FILES = {
    "ch3_genetic": ("summary.json", "config.json", "fig3_3_tradeoff.png"),
    "ch4_heuristic": ("summary.json", "config.json", "fig4_20_ramped_vs_flat.png"),
    "ch5_robustness": ("summary.json", "config.json", "fig5_6_mfpt_vs_sigma.png",
                       "learning_curve.png"),
    "ch6_walking": ("summary.json", "config.json", "fig6_1_energy_speed.png",
                    "learning_loop.png", "walk.gif", "state_trajectory.png"),
}
MARKER = ".reproduce.json"
MAIN_FIGURE = "ch6_walking/fig6_1_energy_speed.png"
"""The figure the README shows."""
TINY_SETS = {
    "ch3_genetic": ["n_ratios=2", "n_seeds=1", "max_generations=2", "n_test_states=1",
                    "n_validation=4", "n_offspring=4", "max_step_time_s=1.5"],
    "ch4_heuristic": ["sel_generations=3", "n_walks=50", "descent_iterations=1",
                      "gradient_iterations=1", "max_step_time_s=1.5", "second_ga.n_ratios=1",
                      "second_ga.n_seeds=1", "second_ga.max_generations=2",
                      "second_ga.n_test_states=1", "second_ga.n_validation=4"],
    "ch5_robustness": ["grid_stride=6", "max_step_time=1.5", "chunk_size=512",
                       "sigmas.num=3", "async.n_steps=2000", "async.record_every=1000",
                       "walk.n_walkers=4", "walk.max_steps=100"],
    "ch6_walking": [],  # ch6 has its own TINY dict (main(argv, tiny=True))
}
"""``--set`` overrides that shrink each experiment to seconds (tests only)."""


def experiments_dir() -> Path:
    """The repository's ``experiments/`` folder (next to the package)."""
    return Path(__file__).resolve().parent.parent / "experiments"


def load_main(name: str) -> Callable:
    """``main`` of ``experiments/<name>.py`` (loaded by path: experiments/ is no package)."""
    path = experiments_dir() / f"{name}.py"
    if not path.exists():
        raise ValueError(f"experiment {name!r}: {path} not found")
    spec = importlib.util.spec_from_file_location(f"_cg_experiment_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


def experiment_argv(name: str, out: Path, quick: bool, tiny: bool) -> list[str]:
    argv = ["--out", str(out / name)]
    if quick or tiny:
        argv.append("--quick")
    if name == "ch4_heuristic":
        argv += ["--set", f"ga_summary={out / 'ch3_genetic' / 'summary.json'}"]
    if name == "ch6_walking":
        argv += ["--set", f"tune.ch4_summary={out / 'ch4_heuristic' / 'summary.json'}"]
    if tiny:
        for s in TINY_SETS[name]:
            argv += ["--set", s]
    return argv


def is_complete(out: Path, name: str, argv: list[str]) -> bool:
    d = out / name
    if not all((d / f).exists() for f in EXPECTED_FILES[name]):
        return False
    try:
        rec = json.loads((d / MARKER).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return rec.get("argv") == argv


def reproduce(out="results/reproduce", *, quick: bool = True, tiny: bool = False,
              only=None, force: bool = False, mains: dict | None = None,
              progress: bool = True) -> dict:
    """Run the experiments in order, skipping complete ones; write ``<out>/summary.md``.

    only: subset of :data:`EXPERIMENTS`; force: rerun complete phases; mains: name -> main
    callables (default: loaded from ``experiments/``; tests inject small ones).
    Returns {name: {"status": "ran" | "skipped", "seconds": s}}.
    """
    from compassgait.io import write_json

    out = Path(out)
    names = list(EXPERIMENTS if only is None else only)
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad:
        raise ValueError(f"only={bad}: unknown experiments; choose from {EXPERIMENTS}")
    out.mkdir(parents=True, exist_ok=True)
    status = {}
    from tqdm.auto import tqdm

    bar = tqdm(names, desc="reproduce", unit="experiment", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        argv = experiment_argv(name, out, quick, tiny)
        if not force and is_complete(out, name, argv):
            status[name] = {"status": "skipped", "seconds": 0.0}
            print(f"[reproduce] {name}: complete, skipped")
            continue
        main = (mains or {}).get(name) or load_main(name)
        print(f"[reproduce] {name}: running {' '.join(argv)}")
        t0 = time.perf_counter()
        if name == "ch6_walking" and tiny and mains is None:
            main(argv, tiny=True)
        else:
            main(argv)
        dt = time.perf_counter() - t0
        missing = [f for f in EXPECTED_FILES[name] if not (out / name / f).exists()]
        if missing:
            raise RuntimeError(f"experiment {name} finished without writing {missing}")
        write_json(out / name / MARKER, {"argv": argv, "seconds": dt})
        status[name] = {"status": "ran", "seconds": dt}
        print(f"[reproduce] {name}: done in {dt:.0f} s")
    write_summary_md(out, quick=quick or tiny, status=status)
    return status


# --- summary.md ------------------------------------------------------------------------------

def _get(d, path, default=None):
    for p in path.split("."):
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _rows(name: str, s: dict) -> list[tuple[str, str, str, str]]:
    """(quantity, thesis, project, note) rows for one experiment's summary."""
    th = s.get("thesis", {}) if isinstance(s.get("thesis"), dict) else {}
    rows = []
    if name == "ch3_genetic":
        for p in ("min_point", "max_point"):
            rows.append((f"GA {p.replace('_', ' ')} (speed m/s, SCT 3g)", _fmt(th.get(p)),
                         _fmt({"speed": _get(s, f"{p}.speed"),
                               "sct": _get(s, f"{p}.sct_thesis_3g")}), "Fig. 3.3"))
        rows.append(("Fig. 3.3 quadratic fit (3g)", _fmt(th.get("fig3_3_fit_coefficients")),
                     _fmt(_get(s, "quadratic_fit_thesis_3g.coefficients")),
                     f"R² thesis {_fmt(th.get('fig3_3_r2'))}, here "
                     f"{_fmt(_get(s, 'quadratic_fit_thesis_3g.r2'))}"))
        rows.append(("GA points", _fmt(th.get("n_points")), _fmt(s.get("n_points")), ""))
        rows.append(("minutes per GA point", _fmt(th.get("minutes_per_ga_point")),
                     _fmt((s.get("wall_s") or 0) / 60 / max(1, s.get("n_points") or 1)),
                     "wall time"))
    elif name == "ch4_heuristic":
        rows.append(("ramped/flat speed-range ratio",
                     _fmt(th.get("ramped_vs_flat_speed_range_ratio")),
                     _fmt(_get(s, "ramped_vs_flat.speed_range_ratio")), "Fig. 4.20"))
        rows.append(("flat minus ramped min SCT", _fmt(th.get("flat_extra_min_sct")),
                     _fmt(_get(s, "ramped_vs_flat.flat_minus_ramped_min_sct")), "3g"))
        rows.append(("Table 6.2 bounds (descent at Table 6.1)",
                     _fmt(th.get("table_6_2_bounds")),
                     _fmt(_get(s, "descent.table_6_1.bounds")), "64-probe descent"))
        for k, ours in (("impulse_post_convergence_window",
                         "impulse_post_convergence_max_excursion"),
                        ("all_walks_left_window_after_generations",
                         "all_walks_left_window_at")):
            rows.append((k.replace("_", " "), _fmt(th.get(k)),
                         _fmt(_get(s, f"selection_pressure.{ours}")), "selection pressure"))
    elif name == "ch5_robustness":
        sig = s.get("sigmas_m") or []
        mf = s.get("mfpt_steps") or []
        near = None
        if sig:
            i = min(range(len(sig)), key=lambda j: abs(sig[j] - 0.01))
            near = (sig[i], mf[i])
        rows.append(("MFPT near sigma = 0.01 m [steps]", "~1e3 (statement, Fig. 5.6)",
                     _fmt(near[1]) + f" at sigma {near[0]:.4g}" if near else "n/a",
                     "QSD MFPT of the robustness policy"))
        rows.append(("MFPT at the roughest sigma", "n/a (not tabulated)",
                     _fmt(mf[-1] if mf else None), ""))
        rows.append(("Monte Carlo MFPT (chain walk)", "n/a",
                     _fmt(_get(s, "walk.mfpt_monte_carlo_censored_mle")),
                     f"vs QSD MFPT {_fmt(_get(s, 'walk.mfpt'))}"))
    elif name == "ch6_walking":
        tt = s.get("thesis_triple", {})
        a, b = tt.get("chain_a", {}), tt.get("closed_loop_b_stop", {})
        bn = tt.get("closed_loop_b_nearest", {})
        rows.append(("distinct operating points (6 control sets)",
                     _fmt(th.get("n_operating_points")),
                     _fmt(_get(s, "n_operating_points.printed")),
                     "complete linkage, 0.05 m/s / 0.05 SCT(3g)"))
        rows.append(("distinct operating points, finer action set", "n/a (wished for)",
                     _fmt(_get(s, "n_operating_points.fine")),
                     f"A = {_fmt(_get(s, 'variants.fine.n_actions'))}"))
        rows.append(("1 km walk completed (W = 1, 1.25, 0.0325)", "yes (> 1 km)",
                     f"chain {_fmt(a.get('completed_fraction'))}, closed loop "
                     f"{_fmt(b.get('completed_fraction'))} / nearest "
                     f"{_fmt(bn.get('completed_fraction'))}", "fraction of walkers"))
        for k, lab in (("speed_mps", "mean speed [m/s]"), ("sct_thesis_3g", "SCT (3g)"),
                       ("sct_total_mass", "SCT (6 kg)"), ("falls_per_km", "falls per km"),
                       ("energy_per_step_j", "energy per step [J]")):
            rows.append((lab + ", chain (a) | closed loop (b)", "Fig. 6.1 (not tabulated)",
                         f"{_fmt(a.get(k))} | {_fmt(b.get(k))} (nearest {_fmt(bn.get(k))})",
                         ""))
        rows.append(("MFPT: chain | closed-loop Monte Carlo", "~1e3 steps (ch. 5)",
                     f"{_fmt(tt.get('chain_mfpt'))} | "
                     f"{_fmt(tt.get('closed_loop_mfpt_censored_mle_stop'))}",
                     "censored MLE for (b)"))
        lr = s.get("learn", {})
        rows.append(("learning loop stopping rule met", "yes (10 x 1 km within 5 %)",
                     f"{_fmt(lr.get('converged'))} after {_fmt(lr.get('steps'))} steps, "
                     f"{_fmt(lr.get('falls'))} falls", ""))
        rows.append(("tuned bounds at Table 6.1", _fmt(th.get("table_6_2_bounds")),
                     _fmt(_get(s, "tune.tuned_bounds")), _get(s, "tune.tuned_source", "")))
    return rows


def write_summary_md(out, *, quick: bool, status: dict | None = None) -> Path:
    """``<out>/summary.md``: per experiment, the thesis's values beside the project's."""
    out = Path(out)
    lines = ["# compassgait reproduce: thesis values beside this project's", ""]
    if quick:
        lines += ["**QUICK RUN: coarse grids, few GA runs and walkers — not the thesis's "
                  "resolution.** Rerun without `--quick` for full settings.", ""]
    lines += ["SCT columns say their normalisation: `3g` = E/(3 g D) (the thesis's figures), "
              "`6 kg` = E/(M g D) with the total mass.", ""]
    for name in EXPERIMENTS:
        p = out / name / "summary.json"
        lines += [f"## {name}", ""]
        if not p.exists():
            lines += ["(not run)", ""]
            continue
        try:
            s = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            lines += [f"(summary.json unreadable: {exc})", ""]
            continue
        st = (status or {}).get(name)
        if st:
            quick_flag = s.get("quick")
            cfg_path = out / name / "config.json"
            if quick_flag is None and cfg_path.exists():  # experiments record it in config.json
                quick_flag = json.loads(cfg_path.read_text()).get("quick")
            lines += [f"{st['status']} ({st['seconds']:.0f} s); quick = {quick_flag}", ""]
        lines += ["| quantity | thesis | this project | note |", "|---|---|---|---|"]
        for r in _rows(name, s):
            lines.append("| " + " | ".join(str(c).replace("|", "/") for c in r) + " |")
        figs = sorted(f.name for f in (out / name).glob("*.png")) + sorted(
            f.name for f in (out / name).glob("*.gif"))
        lines += ["", "Figures: " + ", ".join(f"`{name}/{f}`" for f in figs), ""]
    path = out / "summary.md"
    from compassgait.io import atomic_write_bytes

    atomic_write_bytes(path, "\n".join(lines).encode())
    return path


__all__ = ["EXPECTED_FILES", "EXPERIMENTS", "MAIN_FIGURE", "load_main", "reproduce",
           "write_summary_md"]
