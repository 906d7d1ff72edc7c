# Top-level pins of the Jumanji Tetris venv (sourced by setup_venv.sh and .ci/lock.sh) for
# benchmarks/tetris.py's peer rows. jax/jaxlib equal pgjax's constraints.txt, so both sides compile
# with the same XLA; jumanji 1.1.2 imports dm-tree without declaring it. The full resolved set is
# benchmarks/constraints-jumanji.txt.
JUMANJI_PINS="jax==0.10.2 jaxlib==0.10.2 jumanji==1.1.2 dm-tree==0.1.10"
