"""compassgait.cache: content-keyed reuse, recomputation on any key change (config, inputs,
code version), atomic storage; experiment configs retire stale results."""

import json

import numpy as np

from compassgait import cache
from compassgait.experiment import retire_stale_results
from compassgait.io import write_json


def test_cached_phase_reuses_only_an_identical_key(tmp_path, capsys):
    calls = []

    def fn(v):
        def run():
            calls.append(v)
            return {"x": v}
        return run

    assert cache.cached_phase(tmp_path, "p", {"a": 1}, fn(1)) == {"x": 1}
    assert cache.cached_phase(tmp_path, "p", {"a": 1}, fn(2)) == {"x": 1}  # reused
    assert "reused" in capsys.readouterr().out
    assert cache.cached_phase(tmp_path, "p", {"a": 2}, fn(3)) == {"x": 3}  # key changed
    assert "differs in: a" in capsys.readouterr().out
    # a different code version is a different key: recomputed, never reused
    rec = json.loads((tmp_path / "p.json").read_text())
    rec["key"]["code"] = "0" * 16
    write_json(tmp_path / "p.json", rec)
    assert cache.cached_phase(tmp_path, "p", {"a": 2}, fn(4)) == {"x": 4}
    assert calls == [1, 3, 4]


def test_cached_arrays_roundtrip_and_corruption(tmp_path):
    calls = []

    def run():
        calls.append(1)
        return {"a": np.arange(3), "b": np.eye(2)}

    a, reused = cache.cached_arrays(tmp_path, "c", {"k": 1}, run)
    assert not reused
    b, reused = cache.cached_arrays(tmp_path, "c", {"k": 1}, run)
    assert reused and np.array_equal(a["a"], b["a"]) and np.array_equal(a["b"], b["b"])
    (tmp_path / "c.npz").write_bytes(b"not an npz")  # corrupted: recomputed, not an error
    c, reused = cache.cached_arrays(tmp_path, "c", {"k": 1}, run)
    assert not reused and np.array_equal(c["a"], np.arange(3)) and len(calls) == 2


def test_code_version_tracks_the_source(tmp_path):
    v = cache.code_version()
    assert v == cache.code_version() and len(v) == 16
    assert cache.code_version("model") != cache.code_version("mdp")


def test_retire_stale_results_on_a_changed_config(tmp_path):
    write_json(tmp_path / "config.json", {"n": 1, "s": [1, 2]})
    write_json(tmp_path / "summary.json", {"result": 0})
    assert retire_stale_results(tmp_path, {"n": 1, "s": (1, 2)}) == []  # same config (JSON)
    assert (tmp_path / "summary.json").exists()
    assert retire_stale_results(tmp_path, {"n": 2, "s": [1, 2]}) == ["n"]
    assert not (tmp_path / "summary.json").exists()
