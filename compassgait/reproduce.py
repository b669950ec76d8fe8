"""``compassgait reproduce``: run every experiment (chapters 3-6), then write ``summary.md``
and the machine-readable ``record.json``.

Each experiment :mod:`compassgait.experiments.<name>` is called through its ``main(argv)``
with ``--out <DIR>/<name>`` (and ``--quick`` or ``--tiny``, and any ``--set`` overrides that
``--budget-minutes`` chose). Quick, full and tiny runs never share a folder: the default
``<DIR>`` is ``results/reproduce/<mode>``, and a folder that holds another mode's results is
refused. A phase is *complete* when its expected files exist and ``<DIR>/<name>/.reproduce.json``
records the same key — the arguments and the package's code version
(:func:`compassgait.cache.code_version`); complete phases are reused with the wall time and
peak memory measured when they ran, so an interrupted run is rerun without redoing finished
phases (the experiments' own content-keyed caches — transition tables, GA chunks, ch6 phases —
resume the interrupted one).

Outputs: ``summary.md`` puts each of the thesis's reported values beside the project's, with
the gap and, for a large one, a link to the docs section that explains it; ``record.json``
holds ``commit``, ``settings``, ``phases`` (name -> ``wall_s``, ``peak_rss_gib``),
``total_wall_s`` and ``numbers``. Both are built from the same rows (:func:`numbers`), so they
cannot disagree.

**Peak memory per phase.** All phases run in this one process, so the process-lifetime
``ru_maxrss`` would only ever grow. On Linux the kernel's high-water mark is reset before each
phase (``/proc/self/clear_refs`` <- ``5``) and read after it (``VmHWM`` in
``/proc/self/status``): an exact per-phase peak (it includes what earlier phases left
allocated, e.g. JAX's compiled code). Where that is not possible the record says so
(``settings.rss_method``) and gives ``ru_maxrss`` (an upper bound: the peak so far).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

EXPERIMENTS = ("ch3_genetic", "ch4_heuristic", "ch5_robustness", "ch6_walking", "continuous")
"""Run order (ch4 reads ch3's GA points, ch6 reads ch4's Table 6.1 descent, continuous reads
ch6's weight triples and its thesis-pipeline results)."""
EXPECTED_FILES = {
    "ch3_genetic": ("summary.json", "config.json", "fig3_3_tradeoff.png"),
    "ch4_heuristic": ("summary.json", "config.json", "fig4_20_ramped_vs_flat.png"),
    "ch5_robustness": ("summary.json", "config.json", "fig5_6_mfpt_vs_sigma.png",
                       "learning_curve.png"),
    "ch6_walking": ("summary.json", "config.json", "fig6_1_energy_speed.png",
                    "learning_loop.png", "walk.gif", "state_trajectory.png"),
    "continuous": ("summary.json", "config.json", "fig6_1_continuous.png",
                   "fig5_6_continuous.png"),
}
MARKER = ".reproduce.json"
MODE_MARKER = ".reproduce_mode.json"
RECORD = "record.json"
DEFAULT_ROOT = Path("results") / "reproduce"
"""Default parent folder; the run goes to ``DEFAULT_ROOT / mode``."""
MODES = ("quick", "full", "tiny")
MAIN_FIGURE = "continuous/fig6_1_continuous.png"
"""The figure the README shows (Fig. 6.1 walked on the continuous model)."""
PUBLISHED_FIGURES = ("ch3_genetic/fig3_3_tradeoff.png", "ch3_genetic/fig4_12_profile.png",
                     "ch4_heuristic/fig4_18_tuned_vs_ga.png",
                     "ch4_heuristic/fig4_20_ramped_vs_flat.png",
                     "ch5_robustness/fig5_6_mfpt_vs_sigma.png",
                     "ch6_walking/fig6_1_energy_speed.png", "continuous/fig5_6_continuous.png",
                     MAIN_FIGURE)
"""The figures a full run publishes in ``docs/img/`` (``--publish-figures``)."""
MEMORY_LIMIT_GIB = 8.0
"""Issue 10's memory bound for the full run (a phase above it is reported, not stopped)."""
REPO_ROOT = Path(__file__).resolve().parent.parent
"""The checkout the package runs from (``docs/`` lives here in a source checkout)."""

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


def experiment_argv(name: str, out: Path, quick: bool, tiny: bool,
                   overrides: list[str] | None = None) -> list[str]:
    """``main``'s arguments for experiment ``name`` (``overrides``: extra ``--set`` entries)."""
    argv = ["--out", str(out / name)]
    if tiny:
        argv.append("--tiny")
    elif quick:
        argv.append("--quick")
    if name == "ch4_heuristic":
        argv += ["--set", f"ga_summary={out / 'ch3_genetic' / 'summary.json'}"]
    if name == "ch6_walking":
        argv += ["--set", f"tune.ch4_summary={out / 'ch4_heuristic' / 'summary.json'}"]
    if name == "continuous":
        argv += ["--set", f"ch6_summary={out / 'ch6_walking' / 'summary.json'}"]
    for o in overrides or []:
        argv += ["--set", o]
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


# --- measurement: peak memory and progress -------------------------------------------------

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")


def _reset_peak_rss() -> bool:
    """Reset the kernel's RSS high-water mark of this process (Linux); True if done."""
    try:
        _CLEAR_REFS.write_text("5")
        return True
    except OSError:
        return False


def _peak_rss_gib(exact: bool) -> float:
    """``VmHWM`` (since the last reset) if ``exact``, else ``ru_maxrss`` (the peak so far)."""
    if exact:
        try:
            for line in _STATUS.read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 2**20  # kB -> GiB
        except (OSError, ValueError, IndexError):
            pass
    import resource
    import sys

    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / (2**30 if sys.platform == "darwin" else 2**20)  # bytes on macOS, kB on Linux


class _PhaseProgress:
    """Elapsed vs predicted seconds of one phase, with the ETA from the cost model
    (:mod:`compassgait.costmodel`), ticked by a daemon thread: a tqdm bar on a terminal, one
    line a minute otherwise (logs). Past the prediction it says so instead of an ETA."""

    def __init__(self, name: str, predicted_s: float, enabled: bool, every_s: float = 60.0):
        import sys

        self.enabled, self.name, self.every = enabled, name, every_s
        if not enabled:
            return
        self.total = max(1.0, float(predicted_s))
        self.tty = sys.stderr.isatty()
        self.bar = None
        if self.tty:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=round(self.total), desc=f"[reproduce] {name}", unit="s",
                            bar_format="{desc}: {percentage:3.0f}% {n}/{total} s predicted "
                                       "[elapsed {elapsed}, ETA {remaining}]{postfix}")
        self.t0 = time.perf_counter()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._tick, daemon=True)
        self.thread.start()

    def _tick(self):
        last = 0.0
        while not self.stop.wait(1.0 if self.tty else 5.0):
            el = time.perf_counter() - self.t0
            if self.bar is not None:
                if el > self.total:
                    self.bar.total = round(el) + 1
                    self.bar.set_postfix_str(f"past the {self.total:.0f} s prediction",
                                             refresh=False)
                self.bar.n = round(el)
                self.bar.refresh()
            elif el - last >= self.every:
                last = el
                eta = (f"ETA {self.total - el:.0f} s" if el < self.total
                       else f"past the {self.total:.0f} s prediction")
                print(f"[reproduce] {self.name}: {el:.0f} s elapsed of ~{self.total:.0f} s "
                      f"predicted ({eta})", flush=True)

    def close(self):
        if self.enabled:
            self.stop.set()
            self.thread.join()
            if self.bar is not None:
                self.bar.n = self.bar.total = max(1, round(time.perf_counter() - self.t0))
                self.bar.refresh()
                self.bar.close()


def _predicted(name: str, quick: bool, tiny: bool, overrides: list[str] | None) -> float:
    from compassgait import costmodel

    try:
        return sum(costmodel.predict(name, costmodel.resolved_config(name, quick, tiny,
                                                                     overrides)).values())
    except (KeyError, ValueError, TypeError):  # an injected or unknown config: no prediction
        return 0.0


def git_commit(root: Path = REPO_ROOT) -> tuple[str | None, bool | None]:
    """(HEAD's hash, working tree dirty?) of the checkout at ``root``; (None, None) outside
    a git checkout."""
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"],
                             check=True, capture_output=True, text=True, timeout=30).stdout
        if Path(top.strip()).resolve() != Path(root).resolve():
            return None, None  # an installed package inside some other repository
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], check=True, capture_output=True,
                               text=True, timeout=30).stdout.strip() != ""
        return head or None, dirty
    except (OSError, subprocess.SubprocessError):
        return None, None


# --- the run ---------------------------------------------------------------------------------

def reproduce(out=None, *, quick: bool = True, tiny: bool = False,
              only=None, force: bool = False, mains: dict | None = None,
              progress: bool = True, overrides: dict | None = None,
              budget: dict | None = None, record: str | os.PathLike | None = None,
              publish_figures: str | os.PathLike | None = None) -> dict:
    """Run the experiments in order, reusing complete ones; write ``<out>/summary.md`` and
    ``<out>/record.json``.

    out: default ``results/reproduce/<quick|full|tiny>``; only: subset of
    :data:`EXPERIMENTS`; force: rerun complete phases; mains: name -> main callables (default
    :mod:`compassgait.experiments`; tests inject small ones); overrides: name -> ``--set``
    entries (what ``--budget-minutes`` chose, :func:`compassgait.costmodel.choose`); budget:
    that choice, kept in the record; record: also copy ``record.json`` to this path
    (e.g. ``docs/results/full.json``); publish_figures: copy :data:`PUBLISHED_FIGURES` to this
    folder as ``<figure>_<mode>.png`` (e.g. ``docs/img/fig6_1_energy_speed_full.png``).
    Returns {name: {"status": "ran" | "reused", "seconds": s, "peak_rss_gib": g}} (for a
    reused phase, what was measured when it ran).
    """
    from compassgait.io import write_json

    names = list(EXPERIMENTS if only is None else only)
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad:
        raise ValueError(f"only={bad}: unknown experiments; choose from {EXPERIMENTS}")
    overrides = dict(overrides or {})
    bad = [n for n in overrides if n not in EXPERIMENTS]
    if bad:
        raise ValueError(f"overrides={bad}: unknown experiments; choose from {EXPERIMENTS}")
    if record is not None:
        from compassgait.io import check_output_path

        check_output_path(Path(record), "--record", suffix=".json")
    mode = run_mode(quick, tiny)
    out = default_out(quick, tiny) if out is None else Path(out)
    _claim_folder(out, mode)
    status = {}
    exact = None
    todo = [n for n in names if force or completed_record(
        out, n, experiment_argv(n, out, quick, tiny, overrides.get(n))) is None]
    if todo and (mains is None or not set(todo) & set(mains)):
        pred = {n: _predicted(n, quick, tiny, overrides.get(n)) for n in todo}
        print(f"[reproduce] {mode} run in {out}: {len(names) - len(todo)} of {len(names)} "
              f"phases complete; predicted for the rest {sum(pred.values()) / 60:.1f} min ("
              + ", ".join(f"{n} {v:.0f} s" for n, v in pred.items())
              + "; cost model, compassgait/costmodel.py)")
    for i, name in enumerate(names):
        argv = experiment_argv(name, out, quick, tiny, overrides.get(name))
        rec = None if force else completed_record(out, name, argv)
        if rec is not None:
            status[name] = {"status": "reused", "seconds": float(rec.get("seconds", 0.0)),
                            "peak_rss_gib": rec.get("peak_rss_gib")}
            print(f"[reproduce] {i + 1}/{len(names)} {name}: complete (same arguments and "
                  f"code), reused (ran in {status[name]['seconds']:.0f} s)")
            continue
        main = (mains or {}).get(name) or load_main(name)
        pred = _predicted(name, quick, tiny, overrides.get(name))
        print(f"[reproduce] {i + 1}/{len(names)} {name}: running {' '.join(argv)} "
              f"(predicted {pred:.0f} s)")
        from compassgait.experiment import release_compiled

        release_compiled()  # the previous phase's compiled programs and their constants
        exact = _reset_peak_rss()
        bar = _PhaseProgress(name, pred, progress and pred > 0)
        t0 = time.perf_counter()
        try:
            main(argv)
        finally:
            bar.close()
        dt = time.perf_counter() - t0
        rss = _peak_rss_gib(exact)
        missing = [f for f in EXPECTED_FILES[name] if not (out / name / f).exists()]
        if missing:
            raise RuntimeError(f"experiment {name} finished without writing {missing}")
        write_json(out / name / MARKER, {"key": phase_key(argv), "seconds": dt,
                                         "peak_rss_gib": rss,
                                         "rss_method": "VmHWM" if exact else "ru_maxrss"})
        status[name] = {"status": "ran", "seconds": dt, "peak_rss_gib": rss}
        print(f"[reproduce] {name}: done in {dt:.0f} s, peak RSS {rss:.2f} GiB")
        if rss > MEMORY_LIMIT_GIB:
            print(f"[reproduce] WARNING: {name} peaked at {rss:.2f} GiB, above the "
                  f"{MEMORY_LIMIT_GIB:g} GiB the full run is meant to stay under")
    write_summary_md(out, quick=quick or tiny, status=status, budget=budget)
    rec_path = write_record(out, mode=mode, status=status, overrides=overrides, budget=budget)
    if record is not None:
        import shutil

        Path(record).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rec_path, record)
        print(f"[reproduce] record copied to {record}")
    if publish_figures is not None:
        import shutil

        dest = Path(publish_figures)
        dest.mkdir(parents=True, exist_ok=True)
        for f in PUBLISHED_FIGURES:
            src_f = out / f
            if src_f.exists():
                target = dest / f"{src_f.stem}_{mode}{src_f.suffix}"
                shutil.copyfile(src_f, target)
                print(f"[reproduce] published {src_f} -> {target}")
    return status


# --- the reported numbers: one list of rows for summary.md and record.json ------------------

DOCS = {
    "results_ch34": ("docs/results.md", "Chapters 3–4: GA sweep, selection pressure, tuned "
                                        "heuristic"),
    "results_ch5": ("docs/results.md", "Chapter 5: robustness value iteration and MFPT vs "
                                       "roughness"),
    "results_ch6": ("docs/results.md", "Chapter 6: the hierarchical walking experiment"),
    "fidelity_ch34": ("docs/fidelity.md", "Chapters 3–4: GA and heuristic tuner vs the appendix "
                                          "code (`genopt3m1.m`, `GetFitnessTestSchedule.m`, "
                                          "`GradientDescentHeuristic.m`, `GetHeuristicFitness.m`)"),
    "fidelity_ch5": ("docs/fidelity.md", "Chapter 5 MDP (terrain, table, VI, MFPT)"),
    "fidelity_ch6": ("docs/fidelity.md", "Chapter 6 walking: choices where the thesis is silent"),
    "results_grid": ("docs/results.md", "Chapter 6: where the grid decides the answer"),
    "results_continuous": ("docs/results.md", "Chapter 6 on the continuous model"),
    "performance_ch34": ("docs/performance.md", "Chapters 3–4: GA sweep and tuners (CPU, 2 "
                                                "cores, float64, no GPU)"),
}
"""Doc sections that explain the gaps (file, heading); the test checks every heading exists."""
LARGE_GAP = 0.25
"""A gap is *large* (summary.md links its explanation) above 25 % of the thesis's value."""


def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    import re

    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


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


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def gap(thesis, value) -> float | None:
    """Relative gap max|value - thesis| / max|thesis| over matching numbers (scalars, equal
    length lists, dicts by key; a scalar thesis against a dict of values: each value), or
    None where there is nothing numeric to compare."""
    pairs = []
    if _num(thesis) and _num(value):
        pairs = [(thesis, value)]
    elif isinstance(thesis, (list, tuple)) and isinstance(value, (list, tuple)) \
            and len(thesis) == len(value):
        pairs = [(t, v) for t, v in zip(thesis, value) if _num(t) and _num(v)]
    elif isinstance(thesis, dict) and isinstance(value, dict):
        pairs = [(thesis[k], value[k]) for k in thesis if k in value
                 and _num(thesis[k]) and _num(value[k])]
    elif _num(thesis) and isinstance(value, dict):
        pairs = [(thesis, v) for v in value.values() if _num(v)]
    if not pairs:
        return None
    scale = max(abs(t) for t, _ in pairs)
    if scale == 0:
        return None
    import math

    g = max(abs(v - t) for t, v in pairs) / scale
    return g if math.isfinite(g) else None


def _inf(v):
    """Infinite numbers (stored in summary.json as +-1e308, :func:`compassgait.io.to_jsonable`)
    as the strings "inf" / "-inf", so neither the record nor summary.md shows 1e308."""
    if isinstance(v, dict):
        return {k: _inf(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_inf(x) for x in v]
    if _num(v) and abs(v) >= 1e300:
        return "inf" if v > 0 else "-inf"
    return v


def _row(experiment, quantity, value, *, thesis=None, thesis_text=None, note="",
         explained_in=()) -> dict:
    """One reported number. ``thesis``: its counterpart (a number, list, dict, or the thesis's
    statement as text), None = new (the thesis reports nothing to compare). An infinite
    value is the string "inf"."""
    value = _inf(value)
    return {"experiment": experiment, "quantity": quantity, "value": value,
            "thesis": thesis, "thesis_text": thesis_text, "new": thesis is None,
            "note": note, "gap": gap(thesis, value),
            "explained_in": [f"{DOCS[k][0]}#{slug(DOCS[k][1])}" for k in explained_in]}


def _rows(name: str, s: dict) -> list[dict]:
    """The reported numbers of one experiment's summary (see :func:`_row`)."""
    th = s.get("thesis", {}) if isinstance(s.get("thesis"), dict) else {}
    rows = []

    def row(*a, **k):
        rows.append(_row(name, *a, **k))

    if name == "ch3_genetic":
        for p in ("min_point", "max_point"):
            row(f"GA {p.replace('_', ' ')} (speed m/s, SCT 3g)",
                {"speed": _get(s, f"{p}.speed"), "sct": _get(s, f"{p}.sct_thesis_3g")},
                thesis=th.get(p), note="Fig. 3.3", explained_in=("results_ch34", "fidelity_ch34"))
        row("Fig. 3.3 quadratic fit (3g)", _get(s, "quadratic_fit_thesis_3g.coefficients"),
            thesis=th.get("fig3_3_fit_coefficients"), note="SCT(3g) = c0 S² + c1 S + c2",
            explained_in=("results_ch34", "fidelity_ch34"))
        row("Fig. 3.3 quadratic fit R² (3g)", _get(s, "quadratic_fit_thesis_3g.r2"),
            thesis=th.get("fig3_3_r2"), explained_in=("results_ch34",))
        row("GA points", s.get("n_points"), thesis=th.get("n_points"),
            explained_in=("results_ch34",))
        row("GA points validated", s.get("n_validated"), note="500-state validation",
            explained_in=("results_ch34",))
        row("minutes per GA point", (s.get("wall_s") or 0) / 60 / max(1, s.get("n_points") or 1),
            thesis=th.get("minutes_per_ga_point"), note="wall time (thesis: its own hardware)",
            explained_in=("performance_ch34",))
    elif name == "ch4_heuristic":
        row("ramped/flat speed-range ratio", _get(s, "ramped_vs_flat.speed_range_ratio"),
            thesis=th.get("ramped_vs_flat_speed_range_ratio"), note="Fig. 4.20",
            explained_in=("results_ch34", "fidelity_ch34"))
        row("flat minus ramped min SCT", _get(s, "ramped_vs_flat.flat_minus_ramped_min_sct"),
            thesis=th.get("flat_extra_min_sct"), note="3g",
            explained_in=("results_ch34", "fidelity_ch34"))
        row("Table 6.2 bounds (descent at Table 6.1)", _get(s, "descent.table_6_1.bounds"),
            thesis=th.get("table_6_2_bounds"), note="64-probe descent",
            explained_in=("results_ch34", "fidelity_ch34"))
        for k, ours in (("impulse_post_convergence_window",
                         "impulse_post_convergence_max_excursion"),
                        ("all_walks_left_window_after_generations",
                         "all_walks_left_window_at")):
            row(k.replace("_", " "), _get(s, f"selection_pressure.{ours}"), thesis=th.get(k),
                note="selection pressure", explained_in=("results_ch34",))
    elif name == "ch5_robustness":
        sig = s.get("sigmas_m") or []
        mf = s.get("mfpt_steps") or []
        near = None
        if sig and mf:
            i = min(range(len(sig)), key=lambda j: abs(sig[j] - 0.01))
            near = (sig[i], mf[i])
        row("MFPT near sigma = 0.01 m [steps]", near[1] if near else None, thesis=1e3,
            thesis_text="~1e3 (statement, Fig. 5.6)",
            note=(f"at sigma {near[0]:.4g} m; " if near else "")
            + "QSD MFPT of the robustness policy", explained_in=("results_ch5", "fidelity_ch5"))
        row("MFPT at the roughest sigma [steps]", mf[-1] if mf else None,
            note="Fig. 5.6 not tabulated")
        row("Monte Carlo MFPT (chain walk) [steps]",
            _get(s, "walk.mfpt_monte_carlo_censored_mle"),
            note=f"vs QSD MFPT {_fmt(_inf(_get(s, 'walk.mfpt')))}")
    elif name == "ch6_walking":
        tt = s.get("thesis_triple", {})
        a, b = tt.get("chain_a", {}), tt.get("closed_loop_b_stop", {})
        bn = tt.get("closed_loop_b_nearest", {})
        row("distinct operating points (6 control sets)", _get(s, "n_operating_points.printed"),
            thesis=th.get("n_operating_points"),
            note="complete linkage, 0.05 m/s / 0.05 SCT(3g)",
            explained_in=("results_ch6", "fidelity_ch6"))
        row("distinct operating points, finer action set", _get(s, "n_operating_points.fine"),
            thesis_text="n/a (wished for)",
            note=f"A = {_fmt(_get(s, 'variants.fine.n_actions'))}")

        def abn(k):
            return {"chain": a.get(k), "closed_loop_stop": b.get(k),
                    "closed_loop_nearest": bn.get(k)}

        row("1 km walk completed (W = 1, 1.25, 0.0325), fraction of walkers",
            abn("completed_fraction"), thesis="yes (> 1 km)",
            explained_in=("results_ch6", "fidelity_ch6"))
        for k, lab in (("speed_mps", "mean speed [m/s]"), ("sct_thesis_3g", "SCT (3g)"),
                       ("sct_total_mass", "SCT (6 kg)"), ("falls_per_km", "falls per km"),
                       ("energy_per_step_j", "energy per step [J]")):
            row(lab + ", chain (a) / closed loop (b)", abn(k),
                thesis_text="Fig. 6.1 (not tabulated)")
        row("MFPT [steps]: chain / closed-loop Monte Carlo",
            {"chain": tt.get("chain_mfpt"),
             "closed_loop_stop": tt.get("closed_loop_mfpt_censored_mle_stop")},
            thesis=1e3, thesis_text="~1e3 steps (ch. 5)", note="censored MLE for (b)",
            explained_in=("results_ch6", "results_ch5"))
        _grid_rows(row, s.get("grid_decides") or {})
        lr = s.get("learn", {})
        row("learning loop: stopping rule met, steps, falls",
            {"converged": lr.get("converged"), "steps": lr.get("steps"),
             "falls": lr.get("falls")}, thesis="yes (10 x 1 km within 5 %)",
            explained_in=("results_ch6",))
        row("tuned bounds at Table 6.1", _get(s, "tune.tuned_bounds"),
            thesis=th.get("table_6_2_bounds"), note=str(_get(s, "tune.tuned_source", "")),
            explained_in=("results_ch6", "results_ch34"))
    elif name == "continuous":
        _continuous_rows(row, s)
    return rows


def _continuous_rows(row, s: dict) -> None:
    """The continuous-model headline: the thesis triple and the sweep walked by the true
    walker, the controllers compared on the same terrain, and the targets."""
    rec = s.get("record") or {}
    tr = rec.get("triples") or []
    tgt = s.get("targets") or {}
    ex = ("results_continuous",)
    row("policy grid states (walk-fitted)", _get(rec, "grid.states"),
        note=str(_get(rec, "grid.recipe", "")))
    if tr:
        c, m = tr[0]["closed_loop"], tr[0]["chain"]
        tp = tr[0].get("thesis_pipeline") or {}
        row("thesis triple: 1 km walks completed on the continuous model",
            {"closed_loop": c["completed_1km"], "successor_lookup_chain": m["completed_1km"],
             "as_in_the_thesis_chain": tp.get("chain_completed_1km"),
             "as_in_the_thesis_closed_loop": tp.get("closed_loop_completed_1km")},
            thesis="yes (> 1 km)", explained_in=ex)
        row("thesis triple: falls, grid exits, walkers (closed loop)",
            {"falls": c["falls"], "grid_exits": c["grid_exits"], "walkers": c["walkers"]},
            note="grid exits walk on (nearest-edge lookup); MFPT counts falls")
        for k, lab in (("speed_mps", "mean speed [m/s]"), ("sct_3g", "SCT (3g)")):
            row(f"thesis triple: {lab}, closed loop / chain",
                {"closed_loop": c[k], "chain": m[k]}, thesis_text="Fig. 6.1 (not tabulated)")
        row("thesis triple: MFPT [steps], closed loop (95 % interval) / chain",
            {"closed_loop": c["mfpt_steps"], "ci95": c["mfpt_ci95"],
             "method": c["mfpt_method"], "chain": m["mfpt_steps"]},
            thesis=1e3, thesis_text="~1e3 steps (ch. 5)", explained_in=ex)
    row("weight triples walking (>= 95 % of 1 km walks), fraction",
        tgt.get("walking_fraction"), note=f"of {len(tr)} triples", explained_in=ex)
    row("walking triples whose chain speed and SCT are within 2 %",
        tgt.get("chain_within_2pct"), note=f"of {len(tgt.get('walking_triples') or [])}")
    row("distinct operating points on the continuous model", _get(s, "operating_points.n"),
        thesis=3, note="closed-loop walks of the walking triples, 0.05 / 0.05 linkage",
        explained_in=ex)
    for name, c in (rec.get("controllers") or {}).items():
        row(f"controller {name}: completed, falls, speed, SCT (3g), MFPT",
            {"completed_1km": c["completed_1km"], "falls": c["falls"],
             "speed_mps": c["speed_mps"], "sct_3g": c["sct_3g"], "mfpt_steps": c["mfpt_steps"]},
            note="same terrain draws for every controller")
    f = rec.get("fig5_6") or {}
    if f.get("sigma_m"):
        for k in ("nearest_chain", "simplex_chain", "best_chain", "closed_loop_binned",
                  "closed_loop_continuous"):
            row(f"Fig. 5.6 robustness MFPT [steps], {k.replace('_', ' ')}",
                ["inf" if v is None else v for v in f[k]],
                note=f"sigma {f['sigma_m'][0]:.4g}..{f['sigma_m'][-1]:.4g} m; inf: no end")
    for k, v in (rec.get("spread") or {}).items():
        row(f"spread over seeds: {k}", {"mean": v["mean"], "sd": v["sd"]},
            note=f"{v['n_seeds']} seeds")


def _grid_rows(row, gd: dict) -> None:
    """Issue 10 item 3 ("where the grid decides the answer"), new numbers (no thesis
    counterpart): per action set, the thesis triple and every operating point."""
    if not gd:
        return
    ex = ("results_grid",)

    def sides(ob):
        return {f"{ax}_{sd}": ob[ax][sd] for ax in ("x1", "x2", "x3", "x4")
                for sd in ("low", "high")}

    tt = {k: v["thesis_triple"] for k, v in gd.items()}
    row("chain successors on a grid edge, thesis triple (per action set)",
        {k: v["chain_successor_edges"]["any"] for k, v in tt.items()},
        note="fraction of 1 km chain-walk successors on any axis's first/last value",
        explained_in=ex)
    row("chain successors on a grid edge per axis side, thesis triple (printed)",
        sides(tt["printed"]["chain_successor_edges"]) if "printed" in tt else None,
        explained_in=ex)
    row("closed-loop steps off Table 5.1's box, thesis triple (stop / nearest)",
        {k: {m: o["any"] for m, o in v["closed_loop_off_box"].items()} for k, v in tt.items()},
        note="fraction of policy lookups at a true state outside [first, last) of an axis",
        explained_in=ex)
    row("closed-loop steps off the box per axis side, thesis triple (printed, nearest)",
        sides(tt["printed"]["closed_loop_off_box"]["nearest"])
        if "printed" in tt and "nearest" in tt["printed"]["closed_loop_off_box"] else None,
        explained_in=ex)
    for k in ("speed_mps", "sct_thesis_3g", "mfpt_steps"):
        row(f"closed loop minus chain, {k}, thesis triple (stop / nearest)",
            {n: {m: g[k] for m, g in v["gap"].items()} for n, v in tt.items()},
            note="MFPT: closed-loop censored MLE minus the chain's QSD MFPT", explained_in=ex)
    for n, v in gd.items():
        pts = v.get("operating_points") or []
        if not pts:
            continue
        row(f"operating points ({n}): chain successors on a grid edge",
            [p["chain_successor_edges"]["any"] for p in pts],
            note="one per operating point (its member nearest the centre)", explained_in=ex)
        row(f"operating points ({n}): closed-loop steps off the box (stop / nearest)",
            [{m: o["any"] for m, o in p["closed_loop_off_box"].items()} for p in pts],
            explained_in=ex)
        for k in ("speed_mps", "sct_thesis_3g", "mfpt_steps"):
            row(f"operating points ({n}): closed loop minus chain, {k} (stop / nearest)",
                [{m: g[k] for m, g in p["gap"].items()} for p in pts], explained_in=ex)
        f = v.get("fastest_point")
        if f:
            row(f"fastest operating point ({n}) at X3's first value (-140 deg/s)",
                {"speed_mps": f["speed_mps"], "chain": f["chain_successors_at_x3_first"],
                 "closed_loop_lookup": f["closed_loop_at_x3_first"],
                 "closed_loop_below_box": f["closed_loop_below_x3_box"]},
                note="fractions of chain successors / closed-loop lookups", explained_in=ex)


def _load_summary(out: Path, name: str):
    p = out / name / "summary.json"
    if not p.exists():
        return None, "(not run)"
    try:
        return json.loads(p.read_text()), None
    except (OSError, json.JSONDecodeError) as exc:
        return None, f"(summary.json unreadable: {exc})"


def numbers(out) -> list[dict]:
    """Every reported number of the run in ``out`` (the rows of ``summary.md``)."""
    rows = []
    for name in EXPERIMENTS:
        s, _ = _load_summary(Path(out), name)
        if s is not None:
            rows += _rows(name, s)
    return rows


def _link(target: str, out: Path) -> str:
    """A Markdown link from ``out/summary.md`` to ``docs/...#anchor`` (relative when the
    docs of this checkout exist, else the repository path as text)."""
    file, _, anchor = target.partition("#")
    heading = next((h for f, h in DOCS.values() if f == file and slug(h) == anchor), anchor)
    label = f"{Path(file).name} § {heading.split(':')[0].split(' (')[0]}"
    doc = REPO_ROOT / file
    if doc.exists():
        rel = os.path.relpath(doc, Path(out).resolve())
        return f"[{label}]({rel}#{anchor})"
    return f"{label} (`{target}`)"


def _flat(v) -> list:
    if isinstance(v, dict):
        return [x for e in v.values() for x in _flat(e)]
    if isinstance(v, (list, tuple)):
        return [x for e in v for x in _flat(e)]
    return [v]


def _gap_cell(r: dict, out: Path) -> str:
    g = r["gap"]
    large = g is None or g > LARGE_GAP
    if r["new"]:
        text = "new"
    elif any(x in ("inf", "-inf") for x in _flat(r["value"])):
        text = "×∞"
    elif g is None:
        text = "statement"
    else:
        t, v = r["thesis"], r["value"]
        if _num(t) and _num(v) and t and v / t >= 10:
            text = f"×{v / t:.3g}"
        else:
            text = f"{100 * g:.0f} %"
    if large and not r["new"] and r["explained_in"]:
        text += "; why: " + ", ".join(_link(e, out) for e in r["explained_in"])
    return text


def write_summary_md(out, *, quick: bool, status: dict | None = None,
                     budget: dict | None = None) -> Path:
    """``<out>/summary.md``: per experiment, the thesis's values beside the project's."""
    out = Path(out)
    lines = ["# compassgait reproduce: thesis values beside this project's", ""]
    if quick:
        lines += ["**QUICK RUN: coarse grids, few GA runs and walkers — not the thesis's "
                  "resolution.** Rerun without `--quick` for full settings.", ""]
    if budget and budget.get("level"):
        lines += [f"**BUDGET-REDUCED RUN** (`--budget-minutes {budget['budget_s'] / 60:g}`): "
                  f"level {budget['level']}, {budget['label']} — not the thesis's settings "
                  "everywhere; `record.json` lists the overrides.", ""]
    lines += ["SCT columns say their normalisation: `3g` = E/(3 g D) (the thesis's figures), "
              "`6 kg` = E/(M g D) with the total mass. `gap` = max |this − thesis| / "
              f"max |thesis|; a gap over {100 * LARGE_GAP:.0f} % (or a statement) links the docs "
              "section that explains it; `new` = the thesis reports no such number.", ""]
    if status:
        lines += ["| phase | status | wall [s] | peak RSS [GiB] |", "|---|---|---|---|"]
        for name, st in status.items():
            rss = st.get("peak_rss_gib")
            lines.append(f"| {name} | {st['status']} | {st['seconds']:.0f} | "
                         + (f"{rss:.2f}" if rss is not None else "n/a") + " |")
        total = sum(st["seconds"] for st in status.values())
        peak = max((st.get("peak_rss_gib") or 0.0 for st in status.values()), default=0.0)
        lines += [f"| total | | {total:.0f} | {peak:.2f} (max) |", "",
                  "Times and peaks as measured when each phase ran (also in `record.json`).",
                  ""]
    for name in EXPERIMENTS:
        s, err = _load_summary(out, name)
        lines += [f"## {name}", ""]
        if s is None:
            lines += [err, ""]
            continue
        st = (status or {}).get(name)
        if st:
            quick_flag = s.get("quick")
            cfg_path = out / name / "config.json"
            if quick_flag is None and cfg_path.exists():  # experiments record it in config.json
                quick_flag = json.loads(cfg_path.read_text()).get("quick")
            how = "in" if st["status"] == "ran" else "measured when it ran:"
            rss = st.get("peak_rss_gib")
            lines += [f"{st['status']} ({how} {st['seconds']:.0f} s"
                      + (f", peak RSS {rss:.2f} GiB" if rss is not None else "")
                      + f"); quick = {quick_flag}", ""]
        lines += ["| quantity | thesis | this project | note | gap |", "|---|---|---|---|---|"]
        for r in _rows(name, s):
            thesis = r["thesis_text"] or (_fmt(r["thesis"]) if r["thesis"] is not None
                                          else "n/a")
            cells = (r["quantity"], thesis, _fmt(r["value"]), r["note"], _gap_cell(r, out))
            lines.append("| " + " | ".join(str(c).replace("|", "/") for c in cells) + " |")
        figs = sorted(f.name for f in (out / name).glob("*.png")) + sorted(
            f.name for f in (out / name).glob("*.gif"))
        lines += ["", "Figures: " + ", ".join(f"`{name}/{f}`" for f in figs), ""]
    path = out / "summary.md"
    from compassgait.io import atomic_write_bytes

    atomic_write_bytes(path, "\n".join(lines).encode())
    return path


# --- record.json -----------------------------------------------------------------------------

def write_record(out, *, mode: str, status: dict, overrides: dict | None = None,
                 budget: dict | None = None) -> Path:
    """``<out>/record.json`` with exactly the keys ``commit``, ``settings``, ``phases``,
    ``total_wall_s``, ``numbers`` and ``continuous`` (the continuous experiment's
    ``record``: grid, triples, controllers, fig5_6, spread; None when it did not run).

    ``phases``: the phases of this invocation's status (wall time and peak RSS as measured
    when each ran); ``total_wall_s``: their sum (a run resumed after an interruption loses the
    interrupted part's time); ``settings``: the mode, each experiment's resolved config (its
    ``config.json``), the ``--set`` overrides, the budget choice, the code version, whether the
    tree was dirty, and how RSS was measured.
    """
    from compassgait.cache import code_version
    from compassgait.io import to_jsonable, write_json

    out = Path(out)
    commit, dirty = git_commit()
    configs = {}
    methods = {}
    for name in status:
        try:
            configs[name] = json.loads((out / name / "config.json").read_text())
        except (OSError, json.JSONDecodeError):
            configs[name] = None
        try:
            methods[name] = json.loads((out / name / MARKER).read_text()).get("rss_method")
        except (OSError, json.JSONDecodeError):
            methods[name] = None
    phases = {n: {"wall_s": st["seconds"], "peak_rss_gib": st.get("peak_rss_gib")}
              for n, st in status.items()}
    if budget is not None:
        budget = {k: v for k, v in budget.items() if k != "ladder"} | {
            "ladder": [{"level": s["level"], "label": s["label"],
                        "predicted_total_s": sum(s["predicted_s"].values())}
                       for s in budget.get("ladder", [])]}
    rec = {
        "commit": commit,
        "settings": {"mode": mode, "experiments": configs, "overrides": overrides or {},
                     "budget": budget, "code_version": code_version(), "git_dirty": dirty,
                     "rss_method": methods},
        "phases": phases,
        "total_wall_s": sum(p["wall_s"] for p in phases.values()),
        "numbers": numbers(out),
        # the continuous-model headline (the continuous experiment's record section)
        "continuous": (_load_summary(out, "continuous")[0] or {}).get("record"),
    }
    path = out / RECORD
    write_json(path, to_jsonable(rec))
    return path


__all__ = ["DEFAULT_ROOT", "EXPECTED_FILES", "EXPERIMENTS", "MAIN_FIGURE", "MODES",
           "PUBLISHED_FIGURES", "RECORD", "default_out", "gap", "git_commit", "load_main",
           "numbers", "reproduce", "run_mode", "slug", "write_record", "write_summary_md"]
