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

Outputs (written by :mod:`compassgait.report` from the rows each experiment declares):
``summary.md`` puts each of the thesis's reported values beside the project's, with the gap
and, for a large one, a link to the docs section that explains it; ``record.json`` holds
``commit``, ``settings``, ``phases`` (name -> ``wall_s``, ``peak_rss_gib``), ``total_wall_s``
and ``numbers``. Both are built from the same rows (:func:`numbers`), so they cannot disagree.
Peak memory and progress: :mod:`compassgait.telemetry`.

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
import time
from collections.abc import Callable
from pathlib import Path

from compassgait import telemetry
from compassgait.rows import DOCS, LARGE_GAP, gap, slug  # noqa: F401  (public here too)

EXPERIMENTS = ("ch3_genetic", "ch4_heuristic", "ch5_robustness", "ch6_walking", "continuous",
               "seed_spread")
"""Run order (ch4 reads ch3's GA points, ch6 reads ch4's Table 6.1 descent, continuous reads
ch6's weight triples and its thesis-pipeline results, seed_spread reuses ch3 and ch4 as its
first seed)."""
EXPECTED_FILES = {
    "ch3_genetic": ("summary.json", "config.json", "fig3_3_tradeoff.png"),
    "ch4_heuristic": ("summary.json", "config.json", "fig4_20_ramped_vs_flat.png"),
    "ch5_robustness": ("summary.json", "config.json", "fig5_6_mfpt_vs_sigma.png",
                       "learning_curve.png"),
    "ch6_walking": ("summary.json", "config.json", "fig6_1_energy_speed.png",
                    "learning_loop.png", "walk.gif", "state_trajectory.png"),
    "continuous": ("summary.json", "config.json", "fig6_1_continuous.png",
                   "fig5_6_continuous.png"),
    "seed_spread": ("summary.json", "config.json"),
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
MEMORY_LIMIT_GIB = 16.0
"""The full run's memory bound per phase [GiB], the continuous phase's included (a phase
above it is reported, not stopped)."""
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
    if name == "seed_spread":
        argv += ["--set", f"reuse.ch3_summary={out / 'ch3_genetic' / 'summary.json'}",
                 "--set", f"reuse.ch4_summary={out / 'ch4_heuristic' / 'summary.json'}"]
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


def _predicted(name: str, quick: bool, tiny: bool, overrides: list[str] | None) -> float:
    from compassgait import costmodel

    try:
        return sum(costmodel.predict(name, costmodel.resolved_config(name, quick, tiny,
                                                                     overrides)).values())
    except (KeyError, ValueError, TypeError):  # an injected or unknown config: no prediction
        return 0.0


def git_commit(root: Path = REPO_ROOT) -> tuple[str | None, bool | None]:
    """(HEAD's hash, working tree dirty?) of this checkout
    (:func:`compassgait.telemetry.git_commit`)."""
    return telemetry.git_commit(root)


# --- the run ---------------------------------------------------------------------------------

def _check_args(names: list, overrides: dict, record) -> None:
    """``only``, ``overrides`` and ``record``, before any work."""
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad:
        raise ValueError(f"only={bad}: unknown experiments; choose from {EXPERIMENTS}")
    bad = [n for n in overrides if n not in EXPERIMENTS]
    if bad:
        raise ValueError(f"overrides={bad}: unknown experiments; choose from {EXPERIMENTS}")
    if record is not None:
        from compassgait.io import check_output_path

        check_output_path(Path(record), "--record", suffix=".json")


def _run_phase(name: str, main, argv: list, out: Path, counter: str, pred: float,
               progress: bool) -> dict:
    """Run one experiment's ``main(argv)`` with its progress bar and peak-memory reading;
    write its completion marker -> its status entry."""
    from compassgait.experiment import release_compiled
    from compassgait.io import write_json

    print(f"[reproduce] {counter} {name}: running {' '.join(argv)} (predicted {pred:.0f} s)")
    release_compiled()  # the previous phase's compiled programs and their constants
    exact = telemetry.reset_peak_rss()
    bar = telemetry.PhaseProgress(name, pred, progress and pred > 0)
    t0 = time.perf_counter()
    try:
        main(argv)
    finally:
        bar.close()
    dt = time.perf_counter() - t0
    rss = telemetry.peak_rss_gib(exact)
    missing = [f for f in EXPECTED_FILES[name] if not (out / name / f).exists()]
    if missing:
        raise RuntimeError(f"experiment {name} finished without writing {missing}")
    from compassgait.devices import n_devices  # the phase has initialised JAX already

    write_json(out / name / MARKER, {"key": phase_key(argv), "seconds": dt,
                                     "peak_rss_gib": rss,
                                     "rss_method": "VmHWM" if exact else "ru_maxrss",
                                     "devices": n_devices()})
    print(f"[reproduce] {name}: done in {dt:.0f} s, peak RSS {rss:.2f} GiB")
    if rss > MEMORY_LIMIT_GIB:
        print(f"[reproduce] WARNING: {name} peaked at {rss:.2f} GiB, above the "
              f"{MEMORY_LIMIT_GIB:g} GiB the full run is meant to stay under")
    return {"status": "ran", "seconds": dt, "peak_rss_gib": rss}


def _publish(out: Path, dest: Path, mode: str) -> None:
    """Copy :data:`PUBLISHED_FIGURES` to ``dest`` as ``<figure>_<mode>.png``."""
    import shutil

    dest.mkdir(parents=True, exist_ok=True)
    for f in PUBLISHED_FIGURES:
        src_f = out / f
        if src_f.exists():
            target = dest / f"{src_f.stem}_{mode}{src_f.suffix}"
            shutil.copyfile(src_f, target)
            print(f"[reproduce] published {src_f} -> {target}")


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
    names = list(EXPERIMENTS if only is None else only)
    overrides = dict(overrides or {})
    _check_args(names, overrides, record)
    mode = run_mode(quick, tiny)
    out = default_out(quick, tiny) if out is None else Path(out)
    _claim_folder(out, mode)
    commit = git_commit()  # the code that runs: read before the phases, not after them
    status = {}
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
        status[name] = _run_phase(name, main, argv, out, f"{i + 1}/{len(names)}",
                                  _predicted(name, quick, tiny, overrides.get(name)), progress)
    write_summary_md(out, quick=quick or tiny, status=status, budget=budget)
    rec_path = write_record(out, mode=mode, status=status, overrides=overrides, budget=budget,
                            commit=commit)
    end = git_commit()
    if end != commit:
        print(f"[reproduce] WARNING: the checkout changed during the run (commit, dirty) "
              f"{commit} at the start, {end} at the end; the record names the start's")
    if record is not None:
        import shutil

        Path(record).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(rec_path, record)
        print(f"[reproduce] record copied to {record}")
    if publish_figures is not None:
        _publish(out, Path(publish_figures), mode)
    return status


# --- the reported numbers (compassgait.rows) and the files written from them (report) -------

def numbers(out) -> list[dict]:
    """Every reported number of the run in ``out`` (the rows of ``summary.md``;
    :func:`compassgait.report.numbers`)."""
    from compassgait import report

    return report.numbers(out, EXPERIMENTS)


def write_summary_md(out, *, quick: bool, status: dict | None = None,
                     budget: dict | None = None) -> Path:
    """``<out>/summary.md``: per experiment, the thesis's values beside the project's
    (:func:`compassgait.report.write_summary_md`)."""
    from compassgait import report

    return report.write_summary_md(out, quick=quick, status=status, budget=budget,
                                   experiments=EXPERIMENTS)


def write_record(out, *, mode: str, status: dict, overrides: dict | None = None,
                 budget: dict | None = None, commit: tuple | None = None) -> Path:
    """``<out>/record.json`` (:func:`compassgait.report.write_record`: ``commit``,
    ``settings``, ``phases``, ``total_wall_s``, ``numbers`` and ``continuous``), with
    ``commit`` ((hash, dirty) of the checkout that ran it; default: this checkout's now)."""
    from compassgait import report

    return report.write_record(out, mode=mode, status=status, overrides=overrides,
                               budget=budget, commit=git_commit() if commit is None else commit,
                               marker=MARKER,
                               record_name=RECORD, experiments=EXPERIMENTS)


__all__ = ["DEFAULT_ROOT", "EXPECTED_FILES", "EXPERIMENTS", "MAIN_FIGURE", "MODES",
           "PUBLISHED_FIGURES", "RECORD", "default_out", "gap", "git_commit", "load_main",
           "numbers", "reproduce", "run_mode", "slug", "write_record", "write_summary_md"]
