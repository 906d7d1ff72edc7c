"""Library contracts: every public function of core/, lecture/ and agents/ refuses bad input at the door.

Each case is (call, error type, function, argument name): the call must raise that type with the one
wording of ``pgjax.core.checks``, a single line ``"{function}: {argument} must …"`` (``got …`` where a
value is shown). Then: the same functions under ``jax.jit`` and
``jax.vmap`` (tracers skip the value checks, so compiled code is unaffected) and integer / list
inputs promoted to floats.
"""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgjax.agents import apg, rollout
from pgjax.agents import natural_updates as nt
from pgjax.core import estimators as est
from pgjax.core import natural, networks, normalize
from pgjax.core.policies import categorical, gaussian, gibbs, gibbs_policy, linear_gaussian
from pgjax.lecture import backprop, cpi, ddp, exact, lqr

NAN = float("nan")
T = 5
Z = jnp.zeros(T)
R5 = jnp.arange(1.0, 6.0)
BAD_FLAGS = jnp.array([0.0, 2.0, 0.0, 0.0, 1.0])

THETA = jnp.array([0.3, -0.2])
FEATS = jnp.arange(8.0).reshape(4, 2) / 8.0      # A = 4 actions, d = 2
KEY = jax.random.PRNGKey(0)
CAT = categorical.init(KEY, 3, 4, (8,))
GAU = gaussian.init(KEY, 3, 2, (8,))
LIN = linear_gaussian.init(jnp.array([[0.5, -0.2, 0.1]]), 0.3)

_DI = lqr.double_integrator()
A, B, Q, RR, S0, K0 = (jnp.asarray(x, jnp.float32) for x in (_DI.A, _DI.B, _DI.Q, _DI.R, _DI.sigma0, _DI.K0))
PROB = lqr.LQRProblem(A, B, Q, RR, 4)

GRAD = {"w": jnp.array([1.0, 2.0])}
IDENTITY = lambda v: v

MDP = exact.random_mdp(KEY, 3, 2)
PI = jnp.full((3, 2), 0.5)
MIX = cpi.greedy_mixture_init(None, 4, 2)
NPG = nt.natural_policy_gradient(0.01)
EMPIRICAL = nt.empirical_natural_gradient(0.2, 1e-3, nt.lagrange(1.0))
STATS = normalize.init(jnp.zeros(3))


def _cat_logp(p, o, a):
    return categorical.log_prob(p, o, a)



def _lqr_env(**kw):
    from pgjax.envs.lqr import LQREnv
    args = dict(A=jnp.eye(2), B=jnp.ones((2, 1)), Q=jnp.eye(2), R=jnp.eye(1), sigma0=jnp.eye(2))
    return LQREnv(**{**args, **kw})


def _bandit(**kw):
    from pgjax.envs.bandit import TwoActionBandit
    return TwoActionBandit(**kw)


def _tetris():
    from pgjax.envs import tetris
    return tetris


CASES = {
    # ------------------------------------------------------------------ estimators
    "reward_to_go/discount>1": (lambda: est.reward_to_go(R5, 1.5), ValueError, "reward_to_go", "discount"),
    "reward_to_go/discount NaN": (lambda: est.reward_to_go(R5, NAN), ValueError, "reward_to_go", "discount"),
    "reward_to_go/discount<0 per step": (lambda: est.reward_to_go(R5, -Z - 0.1), ValueError, "reward_to_go",
                                         "discount"),
    "reward_to_go/discount wrong length": (lambda: est.reward_to_go(R5, jnp.ones(4)), ValueError,
                                           "reward_to_go", "discount"),
    "reward_to_go/rewards str": (lambda: est.reward_to_go("abc", 0.9), TypeError, "reward_to_go", "rewards"),
    "reward_to_go/rewards complex": (lambda: est.reward_to_go(R5 + 1j, 0.9), TypeError, "reward_to_go",
                                     "rewards"),
    "reward_to_go/rewards rank 2": (lambda: est.reward_to_go(jnp.zeros((3, 2)), 0.9), ValueError,
                                    "reward_to_go", "rewards"),
    "episode_returns/done non-binary": (lambda: est.episode_returns(R5, BAD_FLAGS), ValueError,
                                        "episode_returns", "done"),
    "discount_weights/time<0": (lambda: est.discount_weights(jnp.array([0, -1, 2]), 0.9), ValueError,
                                "discount_weights", "time"),
    "discount_weights/gamma>1": (lambda: est.discount_weights(jnp.arange(3), 1.1), ValueError,
                                 "discount_weights", "gamma"),
    "policy_gradient_loss/weights length": (lambda: est.policy_gradient_loss(Z, jnp.zeros(4)), ValueError,
                                            "policy_gradient_loss", "weights"),
    "reinforce_loss/done non-binary": (lambda: est.reinforce_loss(Z, R5, BAD_FLAGS), ValueError,
                                       "reinforce_loss", "done"),
    "reward_to_go_loss/discount NaN": (lambda: est.reward_to_go_loss(Z, R5, Z, NAN), ValueError,
                                       "reward_to_go_loss", "discount"),
    "reward_to_go_loss/step_weights": (lambda: est.reward_to_go_loss(Z, R5, Z, 1.0, jnp.zeros((5, 1))),
                                       ValueError, "reward_to_go_loss", "step_weights"),
    "baseline_loss/baseline rank 2": (lambda: est.baseline_loss(Z, R5, Z, jnp.zeros((5, 1))), ValueError,
                                      "baseline_loss", "baseline"),
    "batch_mean_baseline/returns rank 1": (lambda: est.batch_mean_baseline(Z), ValueError,
                                           "batch_mean_baseline", "returns"),
    "batch_mean_baseline/one sequence": (lambda: est.batch_mean_baseline(jnp.zeros((1, 5))), ValueError,
                                         "batch_mean_baseline", "returns"),
    "eligibility_trace_loss/gamma>1": (lambda: est.eligibility_trace_loss(Z, R5, Z, 2.0), ValueError,
                                       "eligibility_trace_loss", "gamma"),
    "eligibility_trace_loss/done": (lambda: est.eligibility_trace_loss(Z, R5, BAD_FLAGS, 0.9), ValueError,
                                    "eligibility_trace_loss", "done"),
    "eligibility_trace_gradient/scores axis": (
        lambda: est.eligibility_trace_gradient(jnp.zeros((4, 2)), R5, Z, 0.9), ValueError,
        "eligibility_trace_gradient", "scores"),
    "eligibility_trace_gradient/scores int": (
        lambda: est.eligibility_trace_gradient(jnp.zeros((5, 2), jnp.int32), R5, Z, 0.9), TypeError,
        "eligibility_trace_gradient", "scores"),
    "td_errors/gamma<0": (lambda: est.td_errors(R5, Z, Z, Z, -0.1), ValueError, "td_errors", "gamma"),
    "td_errors/next_values length": (lambda: est.td_errors(R5, Z, jnp.zeros(4), Z, 0.9), ValueError,
                                     "td_errors", "next_values"),
    "gae_advantages/lam=5": (lambda: est.gae_advantages(R5, Z, Z, Z, Z, 0.9, 5.0), ValueError,
                             "gae_advantages", "lam"),
    "gae_advantages/gamma NaN": (lambda: est.gae_advantages(R5, Z, Z, Z, Z, NAN, 0.9), ValueError,
                                 "gae_advantages", "gamma"),
    "gae_advantages/terminated": (lambda: est.gae_advantages(R5, Z, Z, BAD_FLAGS, Z, 0.9, 0.9), ValueError,
                                  "gae_advantages", "terminated"),
    "gae_advantages/truncated": (lambda: est.gae_advantages(R5, Z, Z, Z, Z + 0.5, 0.9, 0.9), ValueError,
                                 "gae_advantages", "truncated"),
    "gae_advantages/gamma rank 1": (lambda: est.gae_advantages(R5, Z, Z, Z, Z, jnp.ones(2), 0.9), ValueError,
                                    "gae_advantages", "gamma"),
    "actor_critic_loss/advantages": (lambda: est.actor_critic_loss(Z, jnp.zeros(6)), ValueError,
                                     "actor_critic_loss", "advantages"),
    "q_actor_critic_loss/q_values": (lambda: est.q_actor_critic_loss(Z, jnp.zeros((5, 2))), ValueError,
                                     "q_actor_critic_loss", "q_values"),
    "value_loss/targets": (lambda: est.value_loss(Z, jnp.zeros(3)), ValueError, "value_loss", "targets"),
    "ppo_clip_loss/clip_eps<0": (lambda: est.ppo_clip_loss(Z, Z, Z, -0.2), ValueError, "ppo_clip_loss",
                                 "clip_eps"),
    # ------------------------------------------------------------------ policies
    "gibbs.log_prob/action 7 of 4": (lambda: gibbs.log_prob(THETA, FEATS, 7), ValueError, "gibbs.log_prob",
                                     "action"),
    "gibbs.log_prob/action -1": (lambda: gibbs.log_prob(THETA, FEATS, -1), ValueError, "gibbs.log_prob",
                                 "action"),
    "gibbs.log_prob/action float": (lambda: gibbs.log_prob(THETA, FEATS, 1.0), TypeError, "gibbs.log_prob",
                                    "action"),
    "gibbs.log_prob/action rank 1": (lambda: gibbs.log_prob(THETA, FEATS, jnp.array([1])), ValueError,
                                     "gibbs.log_prob", "action"),
    "gibbs.log_prob/mask all False": (lambda: gibbs.log_prob(THETA, FEATS, 0, jnp.zeros(4, bool)), ValueError,
                                      "gibbs.log_prob", "mask"),
    "gibbs.log_prob/mask length": (lambda: gibbs.log_prob(THETA, FEATS, 0, jnp.ones(3, bool)), ValueError,
                                   "gibbs.log_prob", "mask"),
    "gibbs.log_prob/mask non-binary": (lambda: gibbs.log_prob(THETA, FEATS, 0, jnp.array([1, 2, 0, 1])),
                                       TypeError, "gibbs.log_prob", "mask"),
    "gibbs.log_prob/theta rank 2": (lambda: gibbs.log_prob(THETA[None], FEATS, 0), ValueError,
                                    "gibbs.log_prob", "theta"),
    "gibbs.log_prob/features columns": (lambda: gibbs.log_prob(jnp.zeros(3), FEATS, 0), ValueError,
                                        "gibbs.log_prob", "features"),
    "gibbs.score/action 4 of 4": (lambda: gibbs.score(THETA, FEATS, 4), ValueError, "gibbs.score", "action"),
    "gibbs.probs/mask all False": (lambda: gibbs.probs(THETA, FEATS, jnp.zeros(4, bool)), ValueError,
                                   "gibbs.probs", "mask"),
    "gibbs.entropy/features str": (lambda: gibbs.entropy(THETA, "features"), TypeError, "gibbs.entropy",
                                   "features"),
    "gibbs.sample/key": (lambda: gibbs.sample(THETA, FEATS, 3), TypeError, "gibbs.sample", "key"),
    "gibbs.mode/mask all False": (lambda: gibbs.mode(THETA, FEATS, [0, 0, 0, 0]), ValueError, "gibbs.mode",
                                  "mask"),
    "gibbs.init/num_features": (lambda: gibbs.init(0), ValueError, "gibbs.init", "num_features"),
    "categorical.log_prob/action 4 of 4": (lambda: categorical.log_prob(CAT, jnp.zeros(3), 4), ValueError,
                                           "categorical.log_prob", "action"),
    "categorical.log_prob/action -1": (lambda: categorical.log_prob(CAT, jnp.zeros(3), -1), ValueError,
                                       "categorical.log_prob", "action"),
    "categorical.logits/obs size": (lambda: categorical.logits(CAT, jnp.zeros(4)), ValueError,
                                    "categorical.logits", "obs"),
    "categorical.entropy/obs rank": (lambda: categorical.entropy(CAT, jnp.zeros((2, 3))), ValueError,
                                     "categorical.entropy", "obs"),
    "categorical.sample/key": (lambda: categorical.sample(CAT, jnp.zeros(3), jnp.zeros(3)), TypeError,
                               "categorical.sample", "key"),
    "categorical.mode/params int": (
        lambda: categorical.mode(jax.tree.map(lambda x: x.astype(jnp.int32), CAT), jnp.zeros(3)), TypeError,
        "categorical.mode", "params"),
    "gaussian.log_prob/action size": (lambda: gaussian.log_prob(GAU, jnp.zeros(3), jnp.zeros(3)), ValueError,
                                      "gaussian.log_prob", "action"),
    "gaussian.dist/params keys": (lambda: gaussian.dist({"mean": GAU["mean"]}, jnp.zeros(3)), ValueError,
                                  "gaussian.dist", "params"),
    "gaussian.dist/obs size": (lambda: gaussian.dist(GAU, jnp.zeros(5)), ValueError, "gaussian.dist", "obs"),
    "gaussian.mode/bounded_mean": (lambda: gaussian.mode(GAU, jnp.zeros(3), "yes"), TypeError,
                                   "gaussian.mode", "bounded_mean"),
    "gaussian.entropy/log_std rank": (lambda: gaussian.entropy({**GAU, "log_std": jnp.zeros((2, 1))}, None),
                                      ValueError, "gaussian.entropy", "params['log_std']"),
    "diag_gaussian_log_prob/log_std": (lambda: gaussian.diag_gaussian_log_prob(jnp.zeros(2), jnp.zeros(3),
                                                                               jnp.zeros(2)),
                                       ValueError, "diag_gaussian_log_prob", "log_std"),
    "linear_gaussian.init/sigma 0": (lambda: linear_gaussian.init(jnp.ones((1, 3)), 0.0), ValueError,
                                     "linear_gaussian.init", "sigma"),
    "linear_gaussian.init/sigma NaN": (lambda: linear_gaussian.init(jnp.ones((1, 3)), NAN), ValueError,
                                       "linear_gaussian.init", "sigma"),
    "linear_gaussian.init/sigma shape": (lambda: linear_gaussian.init(jnp.ones((1, 3)), jnp.ones(2)),
                                         ValueError, "linear_gaussian.init", "sigma"),
    "linear_gaussian.init/K rank": (lambda: linear_gaussian.init(jnp.ones(3), 0.3), ValueError,
                                    "linear_gaussian.init", "K"),
    "linear_gaussian.dist/x size": (lambda: linear_gaussian.dist(LIN, jnp.zeros(2)), ValueError,
                                    "linear_gaussian.dist", "x"),
    "linear_gaussian.log_prob/u size": (lambda: linear_gaussian.log_prob(LIN, jnp.zeros(3), jnp.zeros(2)),
                                        ValueError, "linear_gaussian.log_prob", "u"),
    "linear_gaussian.sample/key": (lambda: linear_gaussian.sample(LIN, jnp.zeros(3), "key"), TypeError,
                                   "linear_gaussian.sample", "key"),
    # ------------------------------------------------------------------ natural
    "natural_gradient/grad NaN": (lambda: natural.natural_gradient({"w": jnp.array([1.0, NAN])}, IDENTITY),
                                  ValueError, "natural_gradient", "grad"),
    "natural_gradient/grad int": (lambda: natural.natural_gradient({"w": jnp.array([1, 2])}, IDENTITY),
                                  TypeError, "natural_gradient", "grad"),
    "natural_gradient/cg_iters": (lambda: natural.natural_gradient(GRAD, IDENTITY, cg_iters=0), ValueError,
                                  "natural_gradient", "cg_iters"),
    "natural_gradient/fvp": (lambda: natural.natural_gradient(GRAD, jnp.eye(2)), TypeError,
                             "natural_gradient", "fvp"),
    "natural_gradient/tol": (lambda: natural.natural_gradient(GRAD, IDENTITY, tol=-1.0), ValueError,
                             "natural_gradient", "tol"),
    "trust_region_step/max_kl NaN": (lambda: natural.trust_region_step(GRAD, IDENTITY, NAN), ValueError,
                                     "trust_region_step", "max_kl"),
    "trust_region_step/grad inf": (lambda: natural.trust_region_step({"w": jnp.array([jnp.inf, 0.0])},
                                                                     IDENTITY, 0.01),
                                   ValueError, "trust_region_step", "grad"),
    "npg_update/step_size NaN": (lambda: natural.npg_update(GRAD, GRAD, IDENTITY, NAN), ValueError,
                                 "npg_update", "step_size"),
    "npg_update/grad int": (lambda: natural.npg_update(GRAD, {"w": jnp.array([1, 2])}, IDENTITY, 0.1),
                            TypeError, "npg_update", "grad"),
    "trust_region_update/max_kl<0": (lambda: natural.trust_region_update(GRAD, GRAD, IDENTITY, -0.1),
                                     ValueError, "trust_region_update", "max_kl"),
    "trpo_step/backtrack_coef": (lambda: natural.trpo_step(lambda p: 0.0, lambda p: 0.0, GRAD, GRAD, IDENTITY,
                                                           backtrack_coef=1.5),
                                 ValueError, "trpo_step", "backtrack_coef"),
    "trpo_step/kl_fn": (lambda: natural.trpo_step(lambda p: 0.0, None, GRAD, GRAD, IDENTITY), TypeError,
                        "trpo_step", "kl_fn"),
    "empirical_fvp/damping<0": (lambda: natural.empirical_fvp(_cat_logp, CAT, jnp.zeros((2, 3)),
                                                              jnp.zeros(2, jnp.int32), damping=-1.0),
                                ValueError, "empirical_fvp", "damping"),
    "empirical_fvp/params int": (lambda: natural.empirical_fvp(_cat_logp, {"w": jnp.ones(2, jnp.int32)},
                                                               jnp.zeros((2, 3)), jnp.zeros(2, jnp.int32)),
                                 TypeError, "empirical_fvp", "params"),
    "kl_fvp/dist_fn": (lambda: natural.kl_fvp("logits", CAT, jnp.zeros((2, 3))), TypeError, "kl_fvp",
                       "dist_fn"),
    "gauss_newton_kl_fvp/obs batch": (lambda: natural.gauss_newton_kl_fvp(categorical.logits, CAT,
                                                                          jnp.zeros(())),
                                      ValueError, "gauss_newton_kl_fvp", "obs"),
    "mean_kl/dist_fn": (lambda: natural.mean_kl(3, CAT, jnp.zeros((2, 3))), TypeError, "mean_kl", "dist_fn"),
    "categorical_kl/shapes": (lambda: natural.categorical_kl(jnp.zeros(3), jnp.zeros(4)), ValueError,
                              "categorical_kl", "logits_q"),
    "diag_gaussian_kl/shapes": (lambda: natural.diag_gaussian_kl(Z, Z, jnp.zeros(4), Z), ValueError,
                                "diag_gaussian_kl", "mean_q"),
    "pinv_natural_gradient/fisher NaN": (lambda: natural.pinv_natural_gradient(GRAD, jnp.full((2, 2), NAN)),
                                         ValueError, "pinv_natural_gradient", "fisher_matrix"),
    "pinv_natural_gradient/grad int": (lambda: natural.pinv_natural_gradient({"w": jnp.ones(2, int)},
                                                                             jnp.eye(2)),
                                       TypeError, "pinv_natural_gradient", "grad"),
    "explicit_empirical_fisher/log_prob_fn": (lambda: natural.explicit_empirical_fisher(
        None, CAT, jnp.zeros((2, 3)), jnp.zeros(2, jnp.int32)), TypeError, "explicit_empirical_fisher",
        "log_prob_fn"),
    "explicit_kl_fisher/dist_fn": (lambda: natural.explicit_kl_fisher(None, CAT, jnp.zeros((2, 3))),
                                   TypeError, "explicit_kl_fisher", "dist_fn"),
    # ------------------------------------------------------------------ lqr
    "policy_cost/R not PD": (lambda: lqr.policy_cost(A, B, Q, -RR, K0, S0), ValueError, "policy_cost", "R"),
    "policy_cost/R singular": (lambda: lqr.policy_cost(A, B, Q, 0 * RR, K0, S0), ValueError, "policy_cost",
                               "R"),
    "policy_cost/Q indefinite": (lambda: lqr.policy_cost(A, B, jnp.diag(jnp.array([1.0, -1.0])), RR, K0, S0),
                                 ValueError, "policy_cost", "Q"),
    "policy_cost/Q asymmetric": (lambda: lqr.policy_cost(A, B, jnp.array([[1.0, 0.5], [0.0, 1.0]]), RR, K0,
                                                         S0),
                                 ValueError, "policy_cost", "Q"),
    "policy_cost/B rows": (lambda: lqr.policy_cost(A, jnp.ones((3, 1)), Q, RR, K0, S0), ValueError,
                           "policy_cost", "B"),
    "policy_cost/sigma0 not PSD": (lambda: lqr.policy_cost(A, B, Q, RR, K0, -S0), ValueError, "policy_cost",
                                   "sigma0"),
    "policy_cost/K shape": (lambda: lqr.policy_cost(A, B, Q, RR, K0.T, S0), ValueError, "policy_cost", "K"),
    "policy_cost/A NaN": (lambda: lqr.policy_cost(A.at[0, 0].set(NAN), B, Q, RR, K0, S0), ValueError,
                          "policy_cost", "A"),
    "policy_cost/A str": (lambda: lqr.policy_cost("A", B, Q, RR, K0, S0), TypeError, "policy_cost", "A"),
    "policy_gradient/R not PD": (lambda: lqr.policy_gradient(A, B, Q, -RR, K0, S0), ValueError,
                                 "policy_gradient", "R"),
    "natural_policy_gradient/B rows": (lambda: lqr.natural_policy_gradient(A, jnp.ones((1, 1)), Q, RR, K0, S0),
                                       ValueError, "natural_policy_gradient", "B"),
    "gauss_newton_step/Q": (lambda: lqr.gauss_newton_step(A, B, -Q, RR, K0, S0), ValueError,
                            "gauss_newton_step", "Q"),
    "natural_step_size/sigma0": (lambda: lqr.natural_step_size(A, B, Q, RR, K0, jnp.eye(3)), ValueError,
                                 "natural_step_size", "sigma0"),
    "gradient_step_size/K": (lambda: lqr.gradient_step_size(A, B, Q, RR, jnp.zeros((2, 2)), S0), ValueError,
                             "gradient_step_size", "K"),
    "fazel_natural_step_size/K0": (lambda: lqr.fazel_natural_step_size(A, B, Q, RR, K0[0], S0), ValueError,
                                   "fazel_natural_step_size", "K0"),
    "evaluate_policy/R asymmetric": (lambda: lqr.evaluate_policy(A, jnp.ones((2, 2)), Q,
                                                                 jnp.array([[1.0, 1.0], [0.0, 1.0]]),
                                                                 jnp.zeros((2, 2)), S0),
                                     ValueError, "evaluate_policy", "R"),
    "optimise_policy/step_size NaN": (lambda: lqr.optimise_policy(lqr.policy_gradient, A, B, Q, RR, K0, S0, NAN,
                                                                  2, K0),
                                      ValueError, "optimise_policy", "step_size"),
    "optimise_policy/K_star": (lambda: lqr.optimise_policy(lqr.policy_gradient, A, B, Q, RR, K0, S0, 0.1, 2,
                                                           K0.T),
                               ValueError, "optimise_policy", "K_star"),
    "optimise_policy/num_iters": (lambda: lqr.optimise_policy(lqr.policy_gradient, A, B, Q, RR, K0, S0, 0.1,
                                                              0, K0),
                                  ValueError, "optimise_policy", "num_iters"),
    "riccati/horizon": (lambda: lqr.riccati(A, B, Q, RR, 0), ValueError, "riccati", "horizon"),
    "riccati/R": (lambda: lqr.riccati(A, B, Q, -RR, 3), ValueError, "riccati", "R"),
    "riccati/Qf": (lambda: lqr.riccati(A, B, Q, RR, 3, Qf=-Q), ValueError, "riccati", "Qf"),
    "riccati_via_grad/B rows": (lambda: lqr.riccati_via_grad(A, jnp.ones((3, 1)), Q, RR, 3), ValueError,
                                "riccati_via_grad", "B"),
    "infinite_horizon/R": (lambda: lqr.infinite_horizon(A, B, Q, -RR, tol=1e-5), ValueError, "infinite_horizon",
                           "R"),
    "infinite_horizon/tol": (lambda: lqr.infinite_horizon(A, B, Q, RR, tol=-1.0), ValueError,
                             "infinite_horizon", "tol"),
    "is_stabilising/B rows": (lambda: lqr.is_stabilising(A, jnp.ones((3, 1)), K0), ValueError,
                              "is_stabilising", "B"),
    "spectral_radius/K": (lambda: lqr.spectral_radius(A, B, K0.T), ValueError, "spectral_radius", "K"),
    "solve_discrete_lyapunov/S": (lambda: lqr.solve_discrete_lyapunov(A, jnp.eye(3)), ValueError,
                                  "solve_discrete_lyapunov", "S"),
    "psd_sqrt/S indefinite": (lambda: lqr.psd_sqrt(-jnp.eye(2)), ValueError, "psd_sqrt", "S"),
    "psd_sqrt/S not square": (lambda: lqr.psd_sqrt(jnp.ones((2, 3))), ValueError, "psd_sqrt", "S"),
    "rollout_open_loop/x0": (lambda: lqr.rollout_open_loop(PROB, jnp.zeros(3), jnp.zeros((4, 1))), ValueError,
                             "rollout_open_loop", "x0"),
    "open_loop_cost/u": (lambda: lqr.open_loop_cost(PROB, jnp.zeros(2), jnp.zeros((3, 1))), ValueError,
                         "open_loop_cost", "u"),
    "open_loop_grad/problem": (lambda: lqr.open_loop_grad((A, B, Q, RR, 4), jnp.zeros(2), jnp.zeros((4, 1))),
                               TypeError, "open_loop_grad", "problem"),
    "open_loop_adjoint_grad/R": (lambda: lqr.open_loop_adjoint_grad(PROB._replace(R=-RR), jnp.zeros(2),
                                                                    jnp.zeros((4, 1))),
                                 ValueError, "open_loop_adjoint_grad", "problem.R"),
    "open_loop_hessian/horizon": (lambda: lqr.open_loop_hessian(PROB._replace(horizon=0)), ValueError,
                                  "open_loop_hessian", "problem.horizon"),
    "optimise_open_loop/num_steps": (lambda: lqr.optimise_open_loop(PROB, jnp.zeros(2), 0), ValueError,
                                     "optimise_open_loop", "num_steps"),
    "finite_horizon_policy_cost/W": (lambda: lqr.finite_horizon_policy_cost(PROB._replace(W=-Q), K0, S0),
                                     ValueError, "finite_horizon_policy_cost", "problem.W"),
    "finite_horizon_policy_gradient/B": (lambda: lqr.finite_horizon_policy_gradient(
        PROB._replace(B=jnp.ones((3, 1))), K0, S0), ValueError, "finite_horizon_policy_gradient", "problem.B"),
    "rollout_cost/noise": (lambda: lqr.rollout_cost(PROB, K0, jnp.zeros(2), jnp.zeros((3, 2))), ValueError,
                           "rollout_cost", "noise"),
    "rollout_policy_gradient/key": (lambda: lqr.rollout_policy_gradient(PROB, K0, S0, 0, 4), TypeError,
                                    "rollout_policy_gradient", "key"),
    "rollout_policy_gradient/num_samples": (lambda: lqr.rollout_policy_gradient(PROB, K0, S0, KEY, 0),
                                            ValueError, "rollout_policy_gradient", "num_samples"),
    # ------------------------------------------------------------------ more core doors
    "normalize.init/example dict": (lambda: normalize.init({"x": jnp.zeros(3)}), TypeError, "normalize.init",
                                    "example"),
    "normalize.update/batch": (lambda: normalize.update(STATS, jnp.zeros((4, 2))), ValueError, "normalize.update",
                               "batch"),
    "mlp_init/sizes": (lambda: networks.mlp_init(KEY, [3]), ValueError, "mlp_init", "sizes"),
    "batch_mean_baseline/returns N=1": (lambda: est.batch_mean_baseline(jnp.zeros((1, T)), leave_one_out=True),
                                        ValueError, "batch_mean_baseline", "returns"),
    "eligibility_trace_gradient/scores": (lambda: est.eligibility_trace_gradient(
        {"w": jnp.zeros((T - 1, 2))}, R5, Z, 0.9), ValueError, "eligibility_trace_gradient", "scores['w']"),
    "gaussian.log_prob/params keys": (lambda: gaussian.log_prob({"mean": GAU["mean"]}, jnp.zeros(3), jnp.zeros(2)),
                                      ValueError, "gaussian.log_prob", "params"),
    "linear_gaussian.log_prob/x": (lambda: linear_gaussian.log_prob(LIN, jnp.zeros(2), jnp.zeros(1)), ValueError,
                                   "linear_gaussian.log_prob", "x"),
    "linear_gaussian.init/sigma": (lambda: linear_gaussian.init(jnp.ones((2, 3)), jnp.ones(3)), ValueError,
                                   "linear_gaussian.init", "sigma"),
    "gibbs.log_prob/features width": (lambda: gibbs.log_prob(THETA, jnp.zeros((4, 3)), 0), ValueError,
                                      "gibbs.log_prob", "features"),
    "gibbs_policy/feature_scale": (lambda: gibbs_policy(2, feature_scale=[1.0, 2.0, 3.0]), ValueError,
                                   "gibbs_policy", "feature_scale"),
    # ------------------------------------------------------------------ more lecture doors
    "table_values/pi": (lambda: exact.table_values(MDP, jnp.ones((2, 2)), 0.9), ValueError, "table_values", "pi"),
    "policy_gradient_theorem/theta": (lambda: exact.policy_gradient_theorem(MDP, jnp.zeros((2, 2)), 0.9),
                                      ValueError, "policy_gradient_theorem", "theta"),
    "greedy_policy/q": (lambda: cpi.greedy_policy(jnp.ones(3)), ValueError, "greedy_policy", "q"),
    "kl_mixture/pi_prime": (lambda: cpi.kl_mixture(PI, jnp.ones((3, 3)), 0.5), ValueError, "kl_mixture",
                            "pi_prime"),
    "mixture_update/convention": (lambda: cpi.mixture_update(PI, PI, 0.5, convention="nope"), ValueError,
                                  "mixture_update", "convention"),
    "run_cpi/pi0": (lambda: cpi.run_cpi(KEY, MDP, PI[:2], 0.5, 0.9, 5), ValueError, "run_cpi", "pi0"),
    "run_cpi/q_estimator": (lambda: cpi.run_cpi(KEY, MDP, PI, 0.5, 0.9, 5, q_estimator=0.1), TypeError,
                            "run_cpi", "q_estimator"),
    "run_cpi/num_iters": (lambda: cpi.run_cpi(KEY, MDP, PI, 0.5, 0.9, 0), ValueError, "run_cpi", "num_iters"),
    "greedy_mixture_init/max_components": (lambda: cpi.greedy_mixture_init(None, 4, 0), ValueError,
                                           "greedy_mixture_init", "max_components"),
    "add_greedy_component/w": (lambda: cpi.add_greedy_component(MIX, jnp.zeros(3), 0.5), ValueError,
                               "add_greedy_component", "w"),
    "fit_linear_q/targets": (lambda: cpi.fit_linear_q(jnp.zeros((10, 3)), jnp.zeros(9), jnp.ones(10)), ValueError,
                             "fit_linear_q", "targets"),
    "mlp_graph/num_layers": (lambda: backprop.mlp_graph(0), ValueError, "mlp_graph", "num_layers"),
    "backward/output": (lambda: backprop.backward((), {"J": jnp.zeros(())}, "L"), ValueError, "backward", "output"),
    "linear_regression_loss_and_grad/y": (lambda: backprop.linear_regression_loss_and_grad(
        jnp.zeros(2), jnp.zeros((3, 2)), jnp.zeros(4)), ValueError, "linear_regression_loss_and_grad", "y"),
    "fit_mlp/Y": (lambda: backprop.fit_mlp([], jnp.zeros((3, 2)), jnp.zeros((4, 1)), 0.1, 1), ValueError,
                  "fit_mlp", "Y"),
    "solve/x0": (lambda: ddp.solve(None, None, None, jnp.zeros((2, 1)), jnp.zeros((5, 1))), ValueError, "solve",
                 "x0"),
    "solve/u int": (lambda: ddp.solve(None, None, None, jnp.zeros(2), jnp.zeros((5, 1), jnp.int32)), TypeError,
                    "solve", "u"),
    "solve/mu0": (lambda: ddp.solve(None, None, None, jnp.zeros(2), jnp.zeros((5, 1)), mu0=-1.0), ValueError,
                  "solve", "mu0"),
    "solve/alphas": (lambda: ddp.solve(None, None, None, jnp.zeros(2), jnp.zeros((5, 1)), alphas=(0.5, 1.0)),
                     ValueError, "solve", "alphas"),
    # ------------------------------------------------------------------ envs doors
    "LQREnv/B": (lambda: _lqr_env(B=jnp.ones(2)), ValueError, "LQREnv", "B"),
    "LQREnv/Q": (lambda: _lqr_env(Q=jnp.eye(3)), ValueError, "LQREnv", "Q"),
    "LQREnv/sigma0": (lambda: _lqr_env(sigma0=-jnp.eye(2)), ValueError, "LQREnv", "sigma0"),
    "LQREnv.step/action": (lambda: _lqr_env().step(_lqr_env().reset(KEY), jnp.zeros(3)), ValueError,
                           "LQREnv.step", "action"),
    "TwoActionBandit/rewards": (lambda: _bandit(rewards=(1.0, 2.0, 3.0)), ValueError, "TwoActionBandit",
                                "rewards"),
    "afterstate_features/board": (lambda: _tetris().afterstate_features(jnp.zeros((10,), bool), jnp.int32(0)),
                                  ValueError, "afterstate_features", "board"),
    "Tetris.step/action": (lambda: _tetris().Tetris(width=4, height=4).step(
        _tetris().Tetris(width=4, height=4).reset(KEY), jnp.zeros(2, jnp.int32)), ValueError, "Tetris.step",
        "action"),
    # ------------------------------------------------------------------ agents doors
    "reset/num_envs": (lambda: rollout.reset(None, KEY, 0), ValueError, "reset", "num_envs"),
    "evaluate_episodes/max_steps": (lambda: rollout.evaluate_episodes(None, None, None, KEY, 2, 0), ValueError,
                                    "evaluate_episodes", "max_steps"),
    "apg_rewards/truncation_length": (lambda: apg.apg_rewards(None, None, None, KEY, 2, 3, 0.9,
                                                              truncation_length=0),
                                      ValueError, "apg_rewards", "truncation_length"),
    "natural_policy_gradient.update/fvp": (lambda: NPG.update(GRAD, NPG.init(GRAD), GRAD), TypeError,
                                           "natural_policy_gradient.update", "fvp"),
    "empirical_natural_gradient.init/params": (lambda: EMPIRICAL.init({"w": jnp.zeros(5000)}), ValueError,
                                               "empirical_natural_gradient.init", "params"),
    "empirical_natural_gradient.update/scores": (lambda: EMPIRICAL.update(
        GRAD, EMPIRICAL.init(GRAD), GRAD, scores={"w": jnp.zeros((4, 3))}, kl=lambda p: 0.0), ValueError,
        "empirical_natural_gradient.update", "scores"),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_bad_input_is_refused_naming_function_and_argument(case):
    call, error, fn, arg = CASES[case]
    with pytest.raises(error) as info:
        call()
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{fn}: "), msg
    assert re.search(r"(^|\W)" + re.escape(arg) + r"(\W|$)", msg[len(fn) + 2:]), msg
    assert " must " in msg, msg


def test_b_shape_is_reported_as_b_not_a():
    with pytest.raises(ValueError) as info:
        lqr.riccati(A, jnp.ones((3, 1)), Q, RR, 3)
    assert "B must be [n, m] with n = A.shape[0] = 2" in str(info.value)
    assert "A must" not in str(info.value)


# --------------------------------------------------------------------- promotion of integer inputs

def test_integer_inputs_are_promoted_to_floats():
    g = est.reward_to_go(jnp.arange(5), 0.9)
    assert jnp.issubdtype(g.dtype, jnp.floating)
    np.testing.assert_allclose(g, est.reward_to_go(jnp.arange(5.0), 0.9), rtol=1e-6)
    assert float(g[3]) == pytest.approx(3 + 0.9 * 4, rel=1e-6)     # the discount is not truncated to 0
    np.testing.assert_allclose(est.episode_returns([1, 2, 3], [False, True, False]), [3.0, 3.0, 3.0])
    np.testing.assert_allclose(est.td_errors([1, 1], [0, 0], [1, 1], [0, 1], 0.5), [1.5, 1.0])
    np.testing.assert_allclose(est.discount_weights(jnp.arange(3), 0.5), [1.0, 0.5, 0.25])
    np.testing.assert_allclose(gibbs.log_prob(jnp.array([1, 0]), jnp.eye(2, dtype=int), 0),
                               gibbs.log_prob(jnp.array([1.0, 0.0]), jnp.eye(2), 0), rtol=1e-6)
    np.testing.assert_allclose(gibbs.probs(THETA, FEATS, [1, 1, 0, 1])[2], 0.0)   # a 0/1 list mask
    p = linear_gaussian.init([[1, 0, 0]], 1)
    assert p["K"].dtype == jnp.float32 and float(p["log_std"][0]) == 0.0
    np.testing.assert_allclose(natural.categorical_kl(jnp.array([0, 0]), jnp.array([0, 0])), 0.0, atol=1e-7)
    # LQR: integer arrays and nested lists, promoted; same cost as the float system
    cost = lqr.policy_cost(np.array([[1, 1], [0, 1]]), [[0.5], [1]], np.eye(2, dtype=int), [[1]],
                           [[-0.5, -1.0]], np.eye(2, dtype=int))
    np.testing.assert_allclose(cost, lqr.policy_cost(A, B, Q, RR, K0, S0), rtol=1e-6)
    K, V = lqr.riccati([[1, 1], [0, 1]], [[0], [1]], [[1, 0], [0, 1]], [[1]], 3)
    assert K.shape == (3, 1, 2) and jnp.issubdtype(V.dtype, jnp.floating)
    x = lqr.rollout_open_loop(lqr.LQRProblem([[1, 0], [0, 1]], [[1], [0]], [[1, 0], [0, 1]], [[1]], 2),
                              [1, 2], [[1], [1]])
    np.testing.assert_allclose(x, [[1, 2], [2, 2], [3, 2]])


# --------------------------------------------------------------------- jit and vmap: tracers skip values

def test_checked_functions_work_under_jit_and_vmap():
    r = jax.random.normal(KEY, (T,))
    done = jnp.array([0.0, 1.0, 0.0, 0.0, 1.0])
    # jit with traced γ, λ: no value check can run, and the result equals the eager one
    gae = jax.jit(est.gae_advantages)(r, Z, Z, done, Z, 0.9, 0.8)
    np.testing.assert_allclose(gae, est.gae_advantages(r, Z, Z, done, Z, 0.9, 0.8), rtol=1e-6)
    # vmap over a sweep of γ and over a batch of sequences
    gammas = jnp.array([0.0, 0.5, 1.0])
    rtg = jax.vmap(est.reward_to_go, in_axes=(None, 0))(r, gammas)
    np.testing.assert_allclose(rtg[0], r, rtol=1e-6)
    batch = jax.vmap(est.eligibility_trace_loss, in_axes=(0, 0, 0, None))(
        jnp.stack([r, r]), jnp.stack([r, r]), jnp.stack([done, Z]), 0.9)
    assert batch.shape == (2,)
    # tracers skip value checks: a traced γ = 1.5 is not inspected (the caller's responsibility)
    assert jnp.all(jnp.isfinite(jax.jit(est.reward_to_go)(r, 1.5)))
    # policies: vmapped actions (tracers) skip the range check; jitted log-probs equal eager
    acts = jnp.array([0, 3, 1])
    lps = jax.vmap(gibbs.log_prob, in_axes=(None, None, 0))(THETA, FEATS, acts)
    np.testing.assert_allclose(lps[1], gibbs.log_prob(THETA, FEATS, 3), rtol=1e-6)
    np.testing.assert_allclose(jax.jit(gibbs.score)(THETA, FEATS, 2), gibbs.score(THETA, FEATS, 2), rtol=1e-6)
    g = jax.grad(lambda th: gibbs.log_prob(th, FEATS, 1, jnp.array([True, True, False, True])))(THETA)
    assert g.shape == (2,)
    obs = jax.random.normal(KEY, (4, 3))
    assert jax.vmap(categorical.log_prob, in_axes=(None, 0, 0))(CAT, obs, jnp.array([0, 3, 1, 2])).shape == (4,)
    assert jax.jit(gaussian.log_prob)(GAU, obs[0], jnp.zeros(2)).shape == ()
    assert jax.vmap(linear_gaussian.sample, in_axes=(None, 0, None))(LIN, obs, KEY).shape == (4, 1)
    # natural: under jit a NaN gradient is not inspected (tracer); eager, it is refused (above)
    fvp = lambda v: jax.tree.map(lambda x: 2.0 * x, v)
    x = jax.jit(lambda gr: natural.natural_gradient(gr, fvp))(GRAD)
    np.testing.assert_allclose(x["w"], [0.5, 1.0], rtol=1e-5)
    step = jax.jit(lambda gr, eps: natural.trust_region_step(gr, fvp, eps))(GRAD, 0.01)
    assert jnp.all(jnp.isfinite(step["w"]))
    # lqr: jit and vmap over the door-checked functions (the door sees tracers: shapes only)
    c = jax.jit(lqr.policy_cost)(A, B, Q, RR, K0, S0)
    np.testing.assert_allclose(c, lqr.policy_cost(A, B, Q, RR, K0, S0), rtol=1e-5)
    Ks = jnp.stack([K0, 0.9 * K0])
    costs = jax.vmap(lqr.policy_cost, in_axes=(None, None, None, None, 0, None))(A, B, Q, RR, Ks, S0)
    np.testing.assert_allclose(costs[0], c, rtol=1e-5)
    gk = jax.grad(lqr.finite_horizon_policy_cost, argnums=1)(PROB, K0, S0)
    np.testing.assert_allclose(gk, lqr.finite_horizon_policy_gradient(PROB, K0, S0), rtol=1e-4, atol=1e-5)
    vR = jax.vmap(lambda s: lqr.riccati(A, B, Q, s * RR, 3)[0])(jnp.array([1.0, 2.0]))
    assert vR.shape == (2, 3, 1, 2)


def test_shape_and_dtype_checks_still_fire_under_jit():
    """Ranks and dtypes are known while tracing, so the door refuses them inside jit too."""
    with pytest.raises(TypeError, match=r"^natural_gradient: grad\['w'\] must be a floating-point"):
        jax.jit(lambda g: natural.natural_gradient(g, IDENTITY))({"w": jnp.array([1, 2])})
    with pytest.raises(ValueError, match="^gae_advantages: sequence arguments .* values"):
        jax.jit(est.gae_advantages)(R5, jnp.zeros(4), Z, Z, Z, 0.9, 0.9)
    with pytest.raises(ValueError, match="^policy_cost: B must be"):
        jax.jit(lqr.policy_cost)(A, jnp.ones((3, 1)), Q, RR, K0, S0)
    with pytest.raises(TypeError, match="^gibbs.log_prob: action must be an integer"):
        jax.jit(gibbs.log_prob)(THETA, FEATS, 1.0)
