"""Tetris as a placement MDP with afterstate features, in Brax's env protocol (lecture §11.4, §11.9).

The lecture's running example for the Gibbs policy π_θ(a|s) ∝ exp(θᵀf(s,a)) (Eq. 11.4.4): an action
is a placement of the current piece, and f(s,a) are features of the board *after* the placement
(the afterstate). This is the standard RL simplification of Tetris used by Bertsekas & Ioffe (1996),
Kakade (2002, "A natural policy gradient"), Szita & Lőrincz (2006) and Thiery & Scherrer (2009,
"Building controllers for Tetris"): the piece is dropped straight down from above the board, with
no sliding or spinning under overhangs; the current piece is known, the next one is not.

Board. ``board [height, width]`` bool, row 0 is the BOTTOM row, column 0 the left one; True = filled.
Internally each column is a uint32 bit set (bit y = row y), so that a placement costs a few
word operations per column. Boards passed in must have no full row (every reachable board has
none). ``height + 4 <= 31`` (the 4 hidden rows above the top hold a piece that sticks out).

Pieces, index order ``PIECE_NAMES = I O T S Z J L``; rotation 0 is drawn below (top row first)
and rotation k is rotation 0 turned 90° clockwise k times, keeping only distinct shapes
(O: 1, I/S/Z: 2, T/J/L: 4 — 19 oriented pieces)::

    I: ####   O: ##   T: ###   S: .##   Z: ##.   J: #..   L: ..#
              ##      .#.      ##.      .##      ###      ###

Actions. ``a = rotation * width + column``, ``A = 4 * width`` (40 on a 10-wide board): the oriented
piece's leftmost cell goes in ``column``. A placement is masked (invalid) when ``rotation`` is not
below the piece's number of distinct rotations or the piece would stick out to the right
(``column + piece_width > width``). The piece falls until one of its cells rests on a filled cell
or the floor: its lowest row is ``y0 = max_c (h_c - b_c)`` over the columns c it covers, with
h_c the column height and b_c the piece's lowest cell in that column. Full rows are then cleared
and the rows above move down. Reward = number of rows cleared.

Game over (done = 1), the exact rule: after the placement AND its row clears, some cell of the
board lies above the top row (row index >= height); or the next piece has no valid placement
(which cannot happen for width >= 2, checked anyway); or the action itself was masked. So a
piece that sticks out above the top is forgiven when clearing rows brings all of it back inside.

Features (``feature_set``), of the afterstate; ``h_c`` = column height (index of its highest
filled cell + 1, 0 if empty), computed after row clears unless said otherwise:

* ``"bertsekas"`` (Bertsekas & Ioffe 1996), d = 2·width + 2: the ``width`` column heights h_c; the
  ``width − 1`` values |h_c − h_{c+1}|; the maximum height max_c h_c; the number of holes; 1.
* ``"dellacherie"`` (P. Dellacherie's features, as described by Fahey 2003 and Thiery & Scherrer
  2009), d = 6, in this order:

  1. landing height: the height of the middle of the piece where it landed, before row clears,
     with rows numbered from 1 at the bottom: ``y0 + (piece_height + 1) / 2`` (a flat I on the
     floor: 1; an upright I on the floor: 2.5; an O on the floor: 1.5);
  2. eroded piece cells: (rows cleared) × (cells of the placed piece that were in those rows);
  3. row transitions: over every row below the highest filled cell (rows 0 .. max_c h_c − 1),
     the number of horizontally adjacent pairs of cells that differ in occupancy, the left and
     right walls counting as filled (an empty row above the stack counts 0);
  4. column transitions: over every column, the number of vertically adjacent pairs that differ,
     the floor counting as filled and the space above the top as empty;
  5. holes: empty cells with at least one filled cell above them in their column (Σ_c h_c − filled);
  6. cumulative wells: a well cell is an empty cell whose left and right neighbours are filled
     (walls count as filled); a well is a maximal vertical run of well cells in one column, and
     it contributes 1 + 2 + … + depth = depth·(depth+1)/2.

For a losing placement the features are those of the extended board (height + 4 rows, holding
the cells that stick out); the episode ends on it anyway.

Env. ``Tetris(width, height, feature_set)`` is unbatched (batch with ``jax.vmap``). Its obs is
``{"features": [A, d] float32, "mask": [A] bool}``, so ``pgjax.core.policies.gibbs_policy(d)``
applies as is; ``pipeline_state`` is ``TetrisState(board, piece)``. The piece sequence comes from
``state.info["rng"]``, which Brax's AutoResetWrapper does not reset: after a game over it restores
the first reset's empty board and first piece, and the pieces after it are fresh draws.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from pgjax.core import checks

PIECE_NAMES = ("I", "O", "T", "S", "Z", "J", "L")
NUM_PIECES = len(PIECE_NAMES)
NUM_ROTATIONS = 4
FEATURE_SETS = ("bertsekas", "dellacherie")
# Dellacherie's hand-tuned weights for (landing height, eroded cells, row transitions,
# column transitions, holes, cumulative wells) (Fahey 2003; Thiery & Scherrer 2009).
DELLACHERIE_WEIGHTS = (-1.0, 1.0, -1.0, -1.0, -4.0, -1.0)

_PICTURES = {
    "I": ("####",),
    "O": ("##", "##"),
    "T": ("###", ".#."),
    "S": (".##", "##."),
    "Z": ("##.", ".##"),
    "J": ("#..", "###"),
    "L": ("..#", "###"),
}
_HIDDEN_ROWS = 4  # room above the top row for a piece that sticks out
_ABSENT = 1 << 10  # "lowest cell" of a column the piece does not cover; never wins the max


class TetrisState(NamedTuple):
    """Env pipeline state: ``board [height, width]`` bool (row 0 = bottom), ``piece`` int32 in 0..6."""
    board: jax.Array
    piece: jax.Array


class Afterstates(NamedTuple):
    """Every placement of one piece on one board; leading axis A = 4·width placements.

    ``features [A, d]`` float32, ``mask [A]`` bool (valid placement), ``lines [A]`` int32 rows
    cleared, ``boards [A, height, width]`` bool boards after the placement and its clears (cells
    above the top are cut off), ``game_over [A]`` bool (the placement loses). Masked placements
    have zero features and lines, the input board and ``game_over`` False.
    """
    features: jax.Array
    mask: jax.Array
    lines: jax.Array
    boards: jax.Array
    game_over: jax.Array


def num_actions(width: int) -> int:
    """A = 4·width placements (rotation, column)."""
    return NUM_ROTATIONS * width


def num_features(feature_set: str, width: int) -> int:
    """d of a feature set: 2·width + 2 for "bertsekas", 6 for "dellacherie"."""
    _check_feature_set(feature_set)
    return 2 * width + 2 if feature_set == "bertsekas" else 6


def _check_feature_set(feature_set):
    if feature_set not in FEATURE_SETS:
        raise ValueError(f"feature_set must be one of {FEATURE_SETS}, got {feature_set!r}")


def _check_size(height, width):
    if not (isinstance(width, (int, np.integer)) and width >= 2):
        raise ValueError(f"width must be an int >= 2, got {width!r}")
    if not (isinstance(height, (int, np.integer)) and 1 <= height <= 31 - _HIDDEN_ROWS):
        raise ValueError(f"height must be an int in 1..{31 - _HIDDEN_ROWS} (uint32 columns), got {height!r}")


def _oriented_pieces():
    """Per piece, its distinct rotations as arrays of (x, y) cells, y up, min x = min y = 0."""
    out = []
    for name in PIECE_NAMES:
        rows = _PICTURES[name]
        cells = np.array([(x, len(rows) - 1 - r) for r, row in enumerate(rows)
                          for x, ch in enumerate(row) if ch == "#"])
        rots, seen = [], set()
        for _ in range(NUM_ROTATIONS):
            key = tuple(sorted(map(tuple, cells)))
            if key not in seen:
                seen.add(key)
                rots.append(cells)
            cells = np.stack([cells[:, 1], -cells[:, 0]], 1)  # 90° clockwise with y up
            cells = cells - cells.min(0)
        out.append(rots)
    return out


class _Tables(NamedTuple):
    cols: np.ndarray     # [7, A, W] uint32: the piece's cells in column c (bit y), lowest cell at y = 0
    bottom: np.ndarray   # [7, A, W] int32: lowest cell of the piece in column c, _ABSENT if none
    valid: np.ndarray    # [7, A] bool
    height: np.ndarray   # [7, A] int32: piece height (0 where invalid)


@functools.lru_cache(maxsize=None)
def _tables(width: int) -> _Tables:
    """Static placement tables for a board ``width`` wide (built once, in numpy)."""
    a = num_actions(width)
    cols = np.zeros((NUM_PIECES, a, width), np.uint32)
    bottom = np.full((NUM_PIECES, a, width), _ABSENT, np.int32)
    valid = np.zeros((NUM_PIECES, a), bool)
    height = np.zeros((NUM_PIECES, a), np.int32)
    for p, rots in enumerate(_oriented_pieces()):
        for r, cells in enumerate(rots):
            pw = cells[:, 0].max() + 1
            for x in range(width - pw + 1):
                act = r * width + x
                valid[p, act] = True
                height[p, act] = cells[:, 1].max() + 1
                for cx, cy in cells:
                    cols[p, act, x + cx] |= np.uint32(1 << cy)
                    bottom[p, act, x + cx] = min(bottom[p, act, x + cx], cy)
    return _Tables(cols, bottom, valid, height)


def _to_bits(board):
    """[H, W] bool board -> [W] uint32 columns (bit y = row y)."""
    shifts = jnp.arange(board.shape[0], dtype=jnp.uint32)[:, None]
    return jnp.sum(board.astype(jnp.uint32) << shifts, axis=0, dtype=jnp.uint32)


def _to_board(cols, height):
    """[..., W] uint32 columns -> [..., height, W] bool board (rows >= height dropped)."""
    shifts = jnp.arange(height, dtype=jnp.uint32)[:, None]
    return ((cols[..., None, :] >> shifts) & 1).astype(bool)


def _heights(cols):
    return 32 - jax.lax.clz(cols).astype(jnp.int32)


def _popcount(x):
    return jax.lax.population_count(x).astype(jnp.int32)


def _remove_rows(cols, full):
    """Delete the rows set in ``full [n]`` from every column of ``cols [n, W]`` (at most 4 rows)."""
    for _ in range(_HIDDEN_ROWS):  # a placement fills at most 4 rows, so at most 4 are full
        has = full != 0
        r = jnp.where(has, 31 - jax.lax.clz(full), 0).astype(jnp.uint32)[:, None]  # highest first
        removed = (cols & ((jnp.uint32(1) << r) - 1)) | ((cols >> (r + 1)) << r)
        cols = jnp.where(has[:, None], removed, cols)
        full = jnp.where(has, full & ~(jnp.uint32(1) << r[:, 0]), full)
    return cols


def _drop(cols, pcols, bottom, valid):
    """Drop n placements (``pcols, bottom [n, W]``) on one board ``cols [W]``; returns
    (lowest row y0 [n], placed cells [n, W], full rows [n], cleared boards [n, W])."""
    y0 = jnp.where(valid, jnp.max(_heights(cols) - bottom, axis=-1), 0)
    placed = pcols << y0.astype(jnp.uint32)[:, None]
    board = cols | placed
    full = jnp.bitwise_and.reduce(board, axis=-1)
    return y0, placed, full, _remove_rows(board, full)


def _columns(columns, d, start=0):
    """``[n, d]`` float32 with ``columns`` (each ``[n]``) in columns start, start+1, … and zeros elsewhere.

    A sum of one-hot broadcasts rather than a concatenate, because XLA:CPU fuses the sum and runs it faster."""
    eye = np.eye(d, dtype=np.float32)
    return sum(c.astype(jnp.float32)[:, None] * eye[start + i] for i, c in enumerate(columns))


@functools.lru_cache(maxsize=None)
def _bertsekas_matrix(width):
    """[W, 2W + 2] map from column heights to (heights, signed adjacent differences, 0, 0, 0)."""
    m = np.zeros((width, 2 * width + 2), np.float32)
    m[np.arange(width), np.arange(width)] = 1.0
    m[np.arange(width - 1), width + np.arange(width - 1)] = 1.0
    m[np.arange(1, width), width + np.arange(width - 1)] = -1.0
    return m


def _features(after, y0, piece_height, placed, full, rows, feature_set):
    """Afterstate features ``[n, d]`` of cleared boards ``after [n, W]`` (see the module docstring)."""
    h = _heights(after)                                                        # [n, W]
    max_h = jnp.max(h, axis=-1)
    holes = jnp.sum(h - _popcount(after), axis=-1)
    if feature_set == "bertsekas":
        width = after.shape[-1]
        d = 2 * width + 2
        lin = h.astype(jnp.float32) @ _bertsekas_matrix(width)  # a matmul, again no concatenate
        is_diff = (np.arange(d) >= width) & (np.arange(d) < 2 * width - 1)
        return (jnp.where(is_diff, jnp.abs(lin), lin)
                + _columns([max_h, holes, jnp.ones_like(max_h)], d, start=2 * width - 1))
    lines = _popcount(full)
    eroded = lines * jnp.sum(_popcount(placed & full[:, None]), axis=-1)
    landing = y0.astype(jnp.float32) + (piece_height.astype(jnp.float32) + 1.0) / 2.0
    # The walls are handled through the two edge columns apart: padding the board with wall
    # columns (a concatenate) is slower on XLA:CPU.
    left, mid, right, first, last = after[:, :-2], after[:, 1:-1], after[:, 2:], after[:, 0], after[:, -1]
    stack = ((jnp.uint32(1) << max_h.astype(jnp.uint32)) - 1)[:, None]
    row_tr = (jnp.sum(_popcount((after[:, :-1] ^ after[:, 1:]) & stack), axis=-1)
              + _popcount(~first & stack[:, 0]) + _popcount(~last & stack[:, 0]))
    col_tr = jnp.sum(_popcount(after ^ ((after << 1) | 1)), axis=-1)
    wells = (jnp.sum(_well_sums(~mid & left & right, rows), axis=-1)
             + _well_sums(~first & after[:, 1], rows) + _well_sums(~last & after[:, -2], rows))
    return _columns([landing, eroded, row_tr, col_tr, holes, wells], 6)


def _well_sums(well, rows):
    """Σ over the runs of set bits of each word of ``well`` of 1 + 2 + … + run length.

    = Σ_k #{bits with k+1 set bits at and right below them}; ``rows`` bounds a run."""
    run, total = well, _popcount(well)
    for k in range(1, rows):
        run = run & (well << k)
        total = total + _popcount(run)
    return total


def _afterstate_bits(cols, piece, height, width, feature_set):
    """All placements of ``piece`` on one bit board ``cols [W]``; returns (features [A, d],
    mask [A], lines [A], boards after [A, W] (the input where masked), game_over [A])."""
    t = _tables(width)
    valid = jnp.asarray(t.valid)[piece]
    y0, placed, full, after = _drop(cols, jnp.asarray(t.cols)[piece], jnp.asarray(t.bottom)[piece], valid)
    feats = _features(after, y0, jnp.asarray(t.height)[piece], placed, full, height + _HIDDEN_ROWS,
                      feature_set)
    over = jnp.any((after >> height) != 0, axis=-1)
    return (jnp.where(valid[:, None], feats, 0.0), valid, jnp.where(valid, _popcount(full), 0),
            jnp.where(valid[:, None], after, cols[None]), over & valid)


def afterstate_features(board: jax.Array, piece, feature_set: str = "dellacherie") -> Afterstates:
    """Features, mask, lines, boards and game-over flags of all A placements of ``piece`` (§11.4).

    ``board [height, width]`` bool (row 0 = bottom, no full row), ``piece`` int scalar in 0..6;
    returns ``Afterstates`` with leading axis A = 4·width. vmap over boards (``afterstate_features_batch``).
    Features: Bertsekas & Ioffe (1996) or Dellacherie's (Thiery & Scherrer 2009), see the module doc.
    """
    _check_feature_set(feature_set)
    checks.rank("afterstate_features", "board", board, 2)
    checks.rank("afterstate_features", "piece", piece, 0)
    _check_size(*board.shape)
    return _afterstates(board, piece, feature_set)


@functools.partial(jax.jit, static_argnames="feature_set")
def _afterstates(board, piece, feature_set):
    height, width = board.shape
    feats, mask, lines, after, over = _afterstate_bits(
        _to_bits(board), piece, height, width, feature_set)
    return Afterstates(feats, mask, lines, _to_board(after, height), over)


def afterstate_features_batch(boards: jax.Array, pieces: jax.Array,
                              feature_set: str = "dellacherie") -> Afterstates:
    """``afterstate_features`` vmapped over ``boards [B, height, width]`` and ``pieces [B]``; fields get a leading B."""
    _check_feature_set(feature_set)
    checks.rank("afterstate_features_batch", "boards", boards, 3)
    checks.rank("afterstate_features_batch", "pieces", pieces, 1)
    checks.shape("afterstate_features_batch", "pieces", pieces, (jnp.shape(boards)[0],),
                 f"[B] = [{jnp.shape(boards)[0]}] (one piece per board)")
    return jax.vmap(lambda b, p: afterstate_features(b, p, feature_set))(boards, pieces)


def random_boards(key: jax.Array, num: int, height: int = 20, width: int = 10,
                  fill: float = 0.8) -> jax.Array:
    """``[num, height, width]`` random boards with no full row (for benchmarks and feature statistics).

    Column heights are uniform in 0..height; cells below a column's top are filled with
    probability ``fill`` (the rest are holes); one random cell of each full row is then emptied.
    """
    checks.shape("random_boards", "key", key, (2,), "a legacy uint32[2] PRNG key")
    _check_size(height, width)
    return _random_boards(key, num, height, width, fill)


@functools.partial(jax.jit, static_argnames=("num", "height", "width"))
def _random_boards(key, num, height, width, fill):
    k_h, k_fill, k_hole = jax.random.split(key, 3)
    tops = jax.random.randint(k_h, (num, 1, width), 0, height + 1)
    rows = jnp.arange(height)[None, :, None]
    board = (rows < tops) & ((rows == tops - 1) | jax.random.bernoulli(k_fill, fill, (num, height, width)))
    hole = jax.random.randint(k_hole, (num, height, 1), 0, width) == jnp.arange(width)
    return board & ~(jnp.all(board, axis=-1, keepdims=True) & hole)


def bertsekas_scale(width: int, height: int) -> np.ndarray:
    """Diagonal D ``[2W + 2]`` for the Bertsekas features: 1/height on all but the constant feature.

    Heights, height differences, max height and holes are all O(height); D puts them on O(1), so a
    Gibbs policy π ∝ exp(θᵀ D f) with θ = O(1) is not already almost greedy.
    """
    scale = np.full(num_features("bertsekas", width), 1.0 / height, np.float32)
    scale[-1] = 1.0
    return scale


def bertsekas_theta(width: int, holes: float, max_height: float) -> np.ndarray:
    """θ ``[2W + 2]`` over (scaled) Bertsekas features: zero except the max-height and holes weights."""
    theta = np.zeros(num_features("bertsekas", width), np.float32)
    theta[2 * width - 1], theta[2 * width] = max_height, holes
    return theta


class Tetris(Env):
    """Tetris placement MDP (module docstring); obs ``{"features": [A, d], "mask": [A]}``, reward = rows cleared.

    ``width`` × ``height`` board (default 10 × 20), ``feature_set`` "dellacherie" or "bertsekas".
    Unbatched; ``state.info["rng"]`` draws the pieces, uniformly over the 7 tetrominoes.
    """

    def __init__(self, width: int = 10, height: int = 20, feature_set: str = "dellacherie"):
        _check_size(height, width)
        _check_feature_set(feature_set)
        self.width, self.height, self.feature_set = width, height, feature_set

    def _obs(self, cols, piece):
        feats, mask, _, _, _ = _afterstate_bits(cols, piece, self.height, self.width, self.feature_set)
        return {"features": feats, "mask": mask}

    def reset(self, rng: jax.Array) -> State:
        """Empty board and a first piece drawn from ``rng`` (legacy uint32[2] key).

        The rest of the key goes to ``info["rng"]``."""
        checks.shape("Tetris.reset", "rng", rng, (2,), "a legacy uint32[2] PRNG key")
        k_piece, k_next = jax.random.split(rng)
        piece = jax.random.randint(k_piece, (), 0, NUM_PIECES)
        board = jnp.zeros((self.height, self.width), bool)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=TetrisState(board, piece), obs=self._obs(_to_bits(board), piece),
                     reward=zero, done=zero, metrics={}, info={"rng": k_next})

    def step(self, state: State, action: jax.Array) -> State:
        """Place the current piece by ``action`` (int scalar, a = rotation·width + column), clear rows,
        draw the next piece from info["rng"]; reward = rows cleared, done per the module's game-over rule."""
        checks.rank("Tetris.step", "action", action, 0)
        t = _tables(self.width)
        a = jnp.clip(action, 0, self.action_size - 1)
        board, piece = state.pipeline_state
        cols = _to_bits(board)
        valid = jnp.asarray(t.valid)[piece, a] & (a == action)
        _, _, full, after = _drop(cols, jnp.asarray(t.cols)[piece, a][None],
                                  jnp.asarray(t.bottom)[piece, a][None], valid[None])
        after = jnp.where(valid, after[0], cols)
        key, k_piece = jax.random.split(state.info["rng"])
        next_piece = jax.random.randint(k_piece, (), 0, NUM_PIECES)
        obs = self._obs(after, next_piece)
        over = jnp.any((after >> self.height) != 0) | ~valid | ~jnp.any(obs["mask"])
        reward = jnp.where(valid, _popcount(full[0]), 0).astype(jnp.float32)
        info = {**state.info, "rng": key}
        return state.replace(pipeline_state=TetrisState(_to_board(after, self.height), next_piece),
                             obs=obs, reward=reward, done=over.astype(jnp.float32), info=info)

    @property
    def observation_size(self):
        a = self.action_size
        return {"features": (a, num_features(self.feature_set, self.width)), "mask": (a,)}

    @property
    def action_size(self) -> int:
        return num_actions(self.width)

    @property
    def backend(self) -> str:
        return "pgjax"


__all__ = ["PIECE_NAMES", "NUM_PIECES", "NUM_ROTATIONS", "FEATURE_SETS", "DELLACHERIE_WEIGHTS",
           "TetrisState", "Afterstates", "num_actions", "num_features", "afterstate_features",
           "afterstate_features_batch", "random_boards", "bertsekas_scale", "bertsekas_theta", "Tetris"]
