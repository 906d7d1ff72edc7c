# Top-level pins of the rejax PPO comparison venv (sourced by setup_venv.sh and .ci/lock.sh).
# rejax 0.1.3 unpacks five values from gymnax's step, so it crashes on gymnax 1.x (six values):
# gymnax 0.0.9 is the release it runs on. jax/jaxlib equal pgjax's constraints.txt, so both
# sides compile with the same XLA. distrax is rejax's undeclared import. The full resolved set is
# benchmarks/constraints-rejax.txt. brax, mujoco and mujoco-mjx (equal to pgjax's) let rejax run the Brax
# locomotion envs through its brax2gymnax layer (benchmarks/locomotion.py).
REJAX_PINS="jax==0.10.2 jaxlib==0.10.2 rejax==0.1.3 gymnax==0.0.9 distrax==0.1.9 brax==0.14.2 mujoco==4.0.1 mujoco-mjx==3.17.0"
