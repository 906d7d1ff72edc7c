"""``pgjax reproduce``: one small named experiment per claim of the lecture, written to REPORT.md.

``CLAIMS`` is the table: each row names the lecture section and equation, states the claim in one
line, and runs (``run(fast) -> dict``) with pgjax's own functions (``pgjax.lecture.backprop``, ``pgjax.lecture.lqr``,
``pgjax.studies.diagnostics`` over the method table, ``pgjax.core.natural``, ``pgjax.lecture.ddp``), returning the
reference value, the measured value with its uncertainty and a verdict: ``holds``, ``does not
hold`` or ``erratum`` (the lecture's statement is wrong as printed; the row says what is right).
``--fast`` uses fewer samples, never other code. Each row's command reproduces it alone.
"""
from pgjax.studies.reproduce.common import ERRATUM, FAILS, HOLDS, Claim
from pgjax.studies.reproduce.errata_rows import backprop_lqr_errata, notation_errata, pgt_finite_horizon
from pgjax.studies.reproduce.estimator_rows import (discounted_reward_to_go_bias, eligibility_trace_scale,
                                                    exact_critics_unbiased, unbiased_estimators, variance_ordering,
                                                    worked_example)
from pgjax.studies.reproduce.lqr_rows import (_model_ratios, backprop_modules, ddp_linear_is_riccati, ddp_pendulum,
                                              fazel_lqr, lqr_open_loop_gradient, riccati_from_gradients)
from pgjax.studies.reproduce.natural_rows import (cg_early_stopping, cg_in_training, correlated_features, cpi_bound,
                                                  kl_quadratic, tetris_natural_gradient)
from pgjax.studies.reproduce.table import CLAIMS, NOT_YET, check_only, report, run, write

__all__ = ["CLAIMS", "ERRATUM", "FAILS", "HOLDS", "NOT_YET", "Claim", "_model_ratios", "backprop_lqr_errata",
           "backprop_modules", "cg_early_stopping", "cg_in_training", "check_only", "correlated_features", "cpi_bound",
           "ddp_linear_is_riccati", "ddp_pendulum", "discounted_reward_to_go_bias", "eligibility_trace_scale",
           "exact_critics_unbiased", "fazel_lqr", "kl_quadratic", "lqr_open_loop_gradient", "notation_errata",
           "pgt_finite_horizon", "report", "riccati_from_gradients", "run", "tetris_natural_gradient",
           "unbiased_estimators", "variance_ordering", "worked_example", "write"]
