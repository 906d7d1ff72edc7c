# Top-level pins of the Brax PPO comparison venv (sourced by setup_venv.sh and .ci/lock.sh).
# Brax 0.14.2's trainers call jax.device_put_replicated, which jax 0.10 removed: jax 0.9.2 is the
# last release where they run. mujoco/mujoco-mjx equal pgjax's constraints.txt, so both sides
# step the same MJX physics. playground (MuJoCo Playground, for benchmarks/suites.py's DM Control
# peer) installs under these pins without changing any. The full resolved set is constraints-brax.txt.
BRAX_PINS="jax==0.9.2 jaxlib==0.9.2 brax==0.14.2 mujoco-mjx==3.17.0 mujoco==4.0.1 playground==0.2.0"
