"""pgjax.studies: the lecture's claims checked — diagnostics against exact gradients and ``pgjax reproduce``."""
from pgjax.studies import diagnostics, reproduce, tetris_npg
from pgjax.studies.diagnostics import diagnose

__all__ = ["diagnostics", "reproduce", "tetris_npg", "diagnose"]
