"""Tetris: vanilla vs natural policy gradient on the same samples (§11.10, Kakade 2001).

The study lives in ``pgjax.studies.tetris_npg`` (the claim table of ``pgjax reproduce`` runs it from
an installed package); this script runs it with the hardware record printed first.
Usage: ``python experiments/tetris_policy_gradient.py [--fast] [--height 20 --max-pieces 0 ...]``.
"""
import common

from pgjax.studies import tetris_npg

if __name__ == "__main__":
    tetris_npg.main(header=lambda fast: common.hardware_line(common.hardware_record(measure_speed=not fast)))
