"""Tetris policy-gradient experiments (§11.4, §11.9–11.10): the --fast paths of both scripts.

* ``experiments/correlated_features.py --env tetris``: on states from real Tetris games, the vanilla
  step on the effective holes weight is exactly 100× larger with 100 copies of the holes feature (the
  chain rule: each copy's partial derivative equals the holes partial), and the natural steps (pinv,
  CG) agree across the two parameterisations (to float64 round-off); the sampler's legal-placement
  counts are checked against a hand count per piece (17, 9 or 34 on a 10-wide board).
* ``experiments/tetris_policy_gradient.py --fast``: both methods run through ``pgjax.agents.train`` (the natural
  one with ``pgjax.agents.natural_updates.empirical_npg_optimizer``, whose maths tests/test_natural_train.py
  checks), the numbers are finite, lines per game lie in [0, cap·4/width], and the natural steps'
  measured KL is near the budget ε of their quadratic model.
"""

import numpy as np
import pytest
from experiment_scripts import load_experiment

from pgjax.agents.natural_updates import empirical_npg_optimizer

CF = load_experiment("correlated_features")
from pgjax.studies import tetris_npg as TPG  # noqa: E402


def test_tetris_sampler_shapes_and_mask():
    s = CF.tetris_states(0, 40)
    assert s["features"].shape == (40, 40, 2) and s["mask"].shape == (40, 40)
    # Legal placements per piece on a 10-wide board (rotations × columns): I 7+10, O 9, T/J/L 8+9+8+9,
    # S/Z 8+9 — counted by hand, independent of the env's tables.
    assert set(s["mask"].sum(1).tolist()) <= {17, 9, 34}
    f = s["features"][s["mask"]]
    assert np.all(f >= 0) and np.all(f[:, 1] <= 24) and np.all(f == np.round(f))
    assert np.all(s["reward"][s["mask"]] <= 4 - f[:, 0] + 1e-12)  # lines ≤ 4, reward = lines − holes
    assert np.any(f[:, 0] > 0)  # the playing policy leaves some holes: the problem is not trivial


@pytest.mark.long   # the experiment script's fast mode; the reproduce rows run the same library code in make test
def test_correlated_features_tetris_fast(tmp_path):
    r = CF.main(["--env", "tetris", "--fast", "--states", "32", "--updates", "5",
                 "--out", str(tmp_path)])
    np.testing.assert_allclose(r["vanilla_holes_ratio"], CF.NUM_COPIES, rtol=1e-6)
    np.testing.assert_allclose(r["vanilla_height_ratio"], 1.0, rtol=1e-6)
    for method in ("pinv", "cg"):
        assert max(r[f"natural_{method}_weight_diff"]) < 1e-4, method
        assert max(r[f"natural_{method}_kl_diff"]) < 1e-6, method
    assert r["natural_curve_gap"] < 1e-4
    assert (tmp_path / "correlated_features_tetris.png").exists()


@pytest.mark.long   # the experiment script's fast mode; reproduce's tetris_npg row runs studies.tetris_npg in make test
def test_tetris_policy_gradient_fast(tmp_path):
    r = TPG.main(["--fast", "--updates", "2", "--eval-every", "1", "--out", str(tmp_path)])
    cap_lines = 100 * 4 // 10
    for method in ("vanilla", "natural"):
        lines = r[method]["lines"]
        assert np.all(np.isfinite(lines)) and np.all((lines >= 0) & (lines <= cap_lines)), lines
        assert np.all(np.isfinite(r[method]["theta"]))
    np.testing.assert_allclose(r["vanilla"]["lines"][0], r["natural"]["lines"][0])  # same θ0, same eval keys
    kl = r["natural"]["iter_kl"]                 # max_kl = 0.02: ½Δθᵀ(F + δI)Δθ of each step
    assert kl.shape == (2,) and np.all((kl > 0.005) & (kl < 0.06)), kl
    assert TPG.METHODS["natural"][0] is empirical_npg_optimizer
    assert (tmp_path / "tetris_pg.png").exists()
