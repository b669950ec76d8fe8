"""Transition table: entries equal direct step calls; caching, hashing, resume, sharding."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
from conftest import TINY_GRID, TINY_HEIGHTS, TINY_PARAMS, tiny_actions

from compassgait.mdp import FALL_STATE, build_table, load_table
from compassgait.mdp.table import ARRAY_FIELDS, metadata_path, parts_dir
from compassgait.step import step


def _assert_same(t1, t2):
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(t1, name)),
                                      np.asarray(getattr(t2, name)), err_msg=name)


def test_table_shapes_and_fall_row(tiny_table):
    n_act = 2
    s = TINY_GRID.n_states
    assert tiny_table.next_index.shape == (s, n_act, TINY_HEIGHTS.size)
    assert tiny_table.next_index.dtype == np.int32
    assert np.all(np.asarray(tiny_table.next_index[FALL_STATE]) == FALL_STATE)
    for name in ("distance", "duration", "energy"):
        assert np.all(np.asarray(getattr(tiny_table, name))[FALL_STATE] == 0.0)
    nxt = np.asarray(tiny_table.next_index)
    assert nxt.min() >= 0 and nxt.max() < s
    # a real fall always goes to the fall state
    assert np.all(nxt[np.asarray(tiny_table.fallen)] == FALL_STATE)


def test_entries_equal_direct_step_calls(tiny_table):
    actions = tiny_actions()
    states = TINY_GRID.states()
    rng = np.random.default_rng(0)
    checked_success = 0
    for s in rng.choice(np.arange(1, TINY_GRID.n_states), size=6, replace=False):
        for a in range(2):
            act = jax.tree_util.tree_map(lambda v, a=a: v[a], actions)
            out = step(TINY_PARAMS, states[s - 1], act, TINY_HEIGHTS, track_convergence=False)
            ref = np.where(np.asarray(out.fallen), FALL_STATE,
                           np.asarray(TINY_GRID.bin(out.next_state)))
            np.testing.assert_array_equal(np.asarray(tiny_table.next_index[s, a]), ref)
            np.testing.assert_array_equal(np.asarray(tiny_table.fallen[s, a]), out.fallen)
            # same float64 computation, vmapped vs single: equal to rounding
            for name in ("distance", "duration", "energy"):
                np.testing.assert_allclose(np.asarray(getattr(tiny_table, name)[s, a]),
                                           np.asarray(getattr(out, name)), rtol=1e-12,
                                           atol=1e-12)
            checked_success += int(np.sum(ref != 0))
    assert checked_success > 0  # the sample includes steps that land on the grid


def test_save_load_and_cache_reuse(tmp_path, tiny_table):
    path = tmp_path / "t.npz"
    t1 = build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                     chunk_size=64, progress=False)
    _assert_same(t1, tiny_table)
    assert path.exists() and metadata_path(path).exists() and not parts_dir(path).exists()
    meta = json.loads(metadata_path(path).read_text())
    assert meta["spec_hash"] == t1.spec_hash and meta["spec"]["params"]["max_step_time"] == 1.5
    calls = []
    t2 = build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                     chunk_size=64, progress=False, on_chunk=lambda i, n: calls.append(i))
    assert calls == []  # served from the cache
    _assert_same(t1, t2)
    _assert_same(t1, load_table(path, expected_hash=t1.spec_hash))


def test_mismatched_cache_is_rejected(tmp_path):
    path = tmp_path / "t.npz"
    build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                chunk_size=64, progress=False)
    with pytest.raises(ValueError, match="different inputs.*heights"):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS[:4], path=path,
                    progress=False)
    with pytest.raises(ValueError, match="expected"):
        load_table(path, expected_hash="0" * 64)


def test_corrupted_cache_is_rejected(tmp_path, tiny_table):
    path = tmp_path / "t.npz"
    build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                chunk_size=64, progress=False)
    good = path.read_bytes()
    # flip bytes inside the archive: either unreadable or a data-hash mismatch
    bad = bytearray(good)
    mid = len(bad) // 2
    bad[mid:mid + 64] = bytes(64)
    path.write_bytes(bytes(bad))
    with pytest.raises(ValueError, match="corrupted"):
        load_table(path)
    # arrays replaced by different (valid) data: the data hash catches it
    arrays = {n: np.asarray(getattr(tiny_table, n)) for n in ARRAY_FIELDS}
    arrays["distance"] = arrays["distance"] + 1.0
    np.savez(path, heights=TINY_HEIGHTS, **arrays)
    with pytest.raises(ValueError, match="data hash"):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                    progress=False)
    path.write_bytes(good)
    metadata_path(path).write_text("{not json")
    with pytest.raises(ValueError, match="metadata.*corrupted"):
        load_table(path)
    metadata_path(path).unlink()
    with pytest.raises(ValueError, match="missing"):
        load_table(path)


def test_resume_after_interruption_is_bit_identical(tmp_path, tiny_table):
    path = tmp_path / "t.npz"
    first = []

    def interrupt(i, n):
        first.append(i)
        if len(first) == 2:
            raise KeyboardInterrupt  # simulated Ctrl-C after two finished chunks

    with pytest.raises(KeyboardInterrupt):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                    chunk_size=16, progress=False, on_chunk=interrupt)
    assert not path.exists() and len(list(parts_dir(path).glob("chunk_*.npz"))) == 2
    with pytest.raises(ValueError, match="different build"):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                    chunk_size=32, progress=False)
    second = []
    t = build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                    chunk_size=16, progress=False, on_chunk=lambda i, n: second.append(i))
    n_chunks = -(-TINY_GRID.n_grid * 2 // 16)
    assert sorted(first + second) == list(range(n_chunks))  # nothing recomputed
    _assert_same(t, tiny_table)


def test_sharded_build_equals_unsharded(tmp_path, tiny_table):
    """Two forced host devices in a subprocess (the flag must precede the jax import)."""
    out = tmp_path / "sharded.npz"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import jax
        jax.config.update("jax_enable_x64", True)
        assert len(jax.devices()) == 2, jax.devices()
        import numpy as np
        from conftest import TINY_GRID, TINY_HEIGHTS, TINY_PARAMS, tiny_actions
        from compassgait.mdp import build_table
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path={str(out)!r},
                    chunk_size=64, progress=False)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    sharded = load_table(out)
    # Integer outcomes (successor indices, falls) must be identical. The float fields are
    # compared to 1e-12: a 2-device process compiles its own XLA program, and XLA does not
    # promise identical fusion (FMA contraction) across programs; over ~10^3 updates that
    # moves the last bits (measured ≤ 1e-15 here).
    for name in ("next_index", "fallen"):
        np.testing.assert_array_equal(np.asarray(getattr(sharded, name)),
                                      np.asarray(getattr(tiny_table, name)), err_msg=name)
    for name in ("distance", "duration", "energy"):
        np.testing.assert_allclose(np.asarray(getattr(sharded, name)),
                                   np.asarray(getattr(tiny_table, name)), rtol=0, atol=1e-12,
                                   err_msg=name)


def test_bad_inputs():
    with pytest.raises(ValueError, match="stacked Action"):
        build_table(TINY_PARAMS, TINY_GRID, "not an action", TINY_HEIGHTS)
    with pytest.raises(ValueError, match="heights"):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), [])
    with pytest.raises(ValueError, match="chunk_size"):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, chunk_size=0)
    with pytest.raises(ValueError, match=".npz"):
        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path="x.bin")


@pytest.mark.parametrize("n_pairs,chunk,n_dev", [(1, 64, 2), (100, 16, 2), (22_680, 32_768, 2),
                                                 (40_000, 32_768, 2), (1_385_100, 32_768, 2),
                                                 (1_385_100, 8_192, 3), (7, 7, 1)])
def test_chunk_layout_covers_every_pair_with_little_padding(n_pairs, chunk, n_dev):
    from compassgait.mdp.build import chunk_layout

    csize, n_chunks = chunk_layout(n_pairs, chunk, n_dev)
    cap = -(-chunk // n_dev) * n_dev
    assert csize % n_dev == 0 and csize <= cap  # a device multiple, never above the cap
    assert csize * n_chunks >= n_pairs  # every pair is in a chunk
    assert n_chunks == -(-n_pairs // cap)  # as few chunks as the cap allows
    # equal chunks: the padding is less than one device multiple per chunk (was up to a
    # whole chunk: 40,000 pairs in chunks of 32,768 padded 25,536)
    assert csize * n_chunks - n_pairs < n_chunks * n_dev


def test_cli_chunk_default_is_the_library_default():
    from compassgait.commands.mdp import TABLE_CHUNK_SIZE
    from compassgait.mdp.build import DEFAULT_CHUNK_SIZE

    assert TABLE_CHUNK_SIZE == DEFAULT_CHUNK_SIZE
