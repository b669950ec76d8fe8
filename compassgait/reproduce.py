"""``compassgait reproduce``: run every experiment (chapters 3-6), then write ``summary.md``.

Each experiment :mod:`compassgait.experiments.<name>` is called through its ``main(argv)``
with ``--out <DIR>/<name>`` (and ``--quick`` or ``--tiny``). Quick, full and tiny runs never
share a folder: the default ``<DIR>`` is ``results/reproduce/<mode>``, and a folder that holds
another mode's results is refused. A phase is *complete* when its expected files exist and
``<DIR>/<name>/.reproduce.json`` records the same key — the arguments and the package's code
version (:func:`compassgait.cache.code_version`); complete phases are reused (their measured
time is kept), so an interrupted run is rerun without redoing finished phases (the
experiments' own content-keyed caches — transition tables, GA chunks, ch6 phases — resume the
interrupted one). ``summary.md`` puts each of the thesis's reported values beside the
project's, read from the summary.json files.
"""

from __future__ import annotations

import importlib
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
MODE_MARKER = ".reproduce_mode.json"
DEFAULT_ROOT = Path("results") / "reproduce"
"""Default parent folder; the run goes to ``DEFAULT_ROOT / mode``."""
MODES = ("quick", "full", "tiny")
MAIN_FIGURE = "ch6_walking/fig6_1_energy_speed.png"
"""The figure the README shows."""


def run_mode(quick: bool, tiny: bool) -> str:
    """'tiny' (tests), 'quick' or 'full'."""
    return "tiny" if tiny else ("quick" if quick else "full")


def default_out(quick: bool = True, tiny: bool = False) -> Path:
    """``results/reproduce/<mode>``."""
    return DEFAULT_ROOT / run_mode(quick, tiny)


def load_main(name: str) -> Callable:
    """``main`` of :mod:`compassgait.experiments.<name>`."""
    if name not in EXPERIMENTS:
        raise ValueError(f"experiment {name!r}: unknown; choose from {EXPERIMENTS}")
    return importlib.import_module(f"compassgait.experiments.{name}").main


def experiment_argv(name: str, out: Path, quick: bool, tiny: bool) -> list[str]:
    argv = ["--out", str(out / name)]
    if tiny:
        argv.append("--tiny")
    elif quick:
        argv.append("--quick")
    if name == "ch4_heuristic":
        argv += ["--set", f"ga_summary={out / 'ch3_genetic' / 'summary.json'}"]
    if name == "ch6_walking":
        argv += ["--set", f"tune.ch4_summary={out / 'ch4_heuristic' / 'summary.json'}"]
    return argv


def phase_key(argv: list[str]) -> dict:
    """What a finished phase depends on: its arguments and the package's code version."""
    from compassgait.cache import full_key

    return full_key({"argv": argv})


def completed_record(out: Path, name: str, argv: list[str]) -> dict | None:
    """The marker of a complete phase with the same key (None if incomplete or stale)."""
    d = out / name
    if not all((d / f).exists() for f in EXPECTED_FILES[name]):
        return None
    try:
        rec = json.loads((d / MARKER).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return rec if rec.get("key") == phase_key(argv) else None


def _claim_folder(out: Path, mode: str) -> None:
    """Record the run mode of ``out``; refuse a folder that holds another mode's results."""
    from compassgait.io import write_json

    marker = out / MODE_MARKER
    if marker.exists():
        try:
            old = json.loads(marker.read_text()).get("mode")
        except (OSError, json.JSONDecodeError):
            old = None
        if old is not None and old != mode:
            raise ValueError(f"--out {out}: holds {old} results; a {mode} run would mix them. "
                             f"Use another --out (default {DEFAULT_ROOT / mode}) or delete it")
    elif any(out.glob("*/summary.json")):
        raise ValueError(f"--out {out}: holds results of an unknown run mode; use another "
                         f"--out (default {DEFAULT_ROOT / mode}) or delete it")
    out.mkdir(parents=True, exist_ok=True)
    write_json(marker, {"mode": mode})


def reproduce(out=None, *, quick: bool = True, tiny: bool = False,
              only=None, force: bool = False, mains: dict | None = None,
              progress: bool = True) -> dict:
    """Run the experiments in order, reusing complete ones; write ``<out>/summary.md``.

    out: default ``results/reproduce/<quick|full|tiny>``; only: subset of
    :data:`EXPERIMENTS`; force: rerun complete phases; mains: name -> main callables (default
    :mod:`compassgait.experiments`; tests inject small ones).
    Returns {name: {"status": "ran" | "reused", "seconds": s}} (for a reused phase, the
    seconds measured when it ran).
    """
    from compassgait.io import write_json

    names = list(EXPERIMENTS if only is None else only)
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad:
        raise ValueError(f"only={bad}: unknown experiments; choose from {EXPERIMENTS}")
    mode = run_mode(quick, tiny)
    out = default_out(quick, tiny) if out is None else Path(out)
    _claim_folder(out, mode)
    status = {}
    from tqdm.auto import tqdm

    bar = tqdm(names, desc="reproduce", unit="experiment", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        argv = experiment_argv(name, out, quick, tiny)
        rec = None if force else completed_record(out, name, argv)
        if rec is not None:
            status[name] = {"status": "reused", "seconds": float(rec.get("seconds", 0.0))}
            print(f"[reproduce] {name}: complete (same arguments and code), reused "
                  f"(ran in {status[name]['seconds']:.0f} s)")
            continue
        main = (mains or {}).get(name) or load_main(name)
        print(f"[reproduce] {name}: running {' '.join(argv)}")
        t0 = time.perf_counter()
        main(argv)
        dt = time.perf_counter() - t0
        missing = [f for f in EXPECTED_FILES[name] if not (out / name / f).exists()]
        if missing:
            raise RuntimeError(f"experiment {name} finished without writing {missing}")
        write_json(out / name / MARKER, {"key": phase_key(argv), "seconds": dt})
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
            how = "ran" if st["status"] == "ran" else "reused; measured when it ran"
            lines += [f"{st['status']} ({how}: {st['seconds']:.0f} s); quick = {quick_flag}",
                      ""]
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


__all__ = ["DEFAULT_ROOT", "EXPECTED_FILES", "EXPERIMENTS", "MAIN_FIGURE", "MODES",
           "default_out", "load_main", "reproduce", "run_mode", "write_summary_md"]
