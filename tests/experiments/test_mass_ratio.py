"""experiments/mass_ratio: the model families and the ramp test, then the TINY run."""

import json

import numpy as np

from compassgait import thesis
from compassgait.experiments import mass_ratio


def test_mass_families_and_ramp_slopes():
    cfg = dict(mass_ratio.CONFIG, n_mass_ratios=3, ratio_min=0.1, ratio_max=2.0)
    models, meta = mass_ratio.mass_models(cfg)
    assert len(models) == 6
    for p, m in zip(models, meta, strict=True):
        assert np.isclose(float(p.leg_mass) / float(p.hip_mass), m["ratio"], rtol=1e-12)
        if m["family"] == "constant_total_mass":
            assert np.isclose(float(p.total_mass), 6.0, rtol=1e-12)
        else:
            assert float(p.hip_mass) == 2.0
    # the thesis's Fig. 4.12 profile is the 'ramped' one: KP rises, KD falls toward the target
    s_kp, s_kd = mass_ratio.ramp_slopes(np.asarray(thesis.RAMPED_KP_PER_DEG),
                                        np.asarray(thesis.RAMPED_KD_PER_DEG))
    assert s_kp > 0 and s_kd < 0
    # a flat profile has zero slope (exact line fit of a constant)
    flat = mass_ratio.ramp_slopes(np.full(10, 3.0), np.full(10, 1.0))
    assert abs(flat[0]) < 1e-12 and abs(flat[1]) < 1e-12


def test_tiny_run(tmp_path):
    s = mass_ratio.main(["--tiny", "--out", str(tmp_path)])
    assert s["quick"] and s["n_models"] == 4 and s["runs_per_model"] == 2
    assert (tmp_path / "mass_ratio.png").exists()
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    fams = {m["family"] for m in on_disk["models"]}
    assert fams == {"constant_total_mass", "constant_hip_mass"}
