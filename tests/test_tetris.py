"""Tests of pgjax.envs.tetris: hand-computed boards, an independent reference engine, masks,
the game-over rule, the Brax protocol, and two statistical checks of play (lecture §11.4, §11.9)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from brax.envs.base import Env
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper

import tetris_reference as ref
from pgjax.envs import tetris
from pgjax.envs.tetris import Tetris, TetrisState, afterstate_features, afterstate_features_batch
from pgjax.core.policies import gibbs, gibbs_policy

I, O, T, S, Z, J, L = range(7)  # noqa: E741  (the tetromino names)
LAND, ERODED, ROW_TR, COL_TR, HOLES, WELLS = range(6)


def board(*rows_top_first):
    return jnp.asarray(ref.parse(rows_top_first))


def action(rotation, column, width):
    return rotation * width + column


ENV_6x8, ENV_4x4 = Tetris(6, 8), Tetris(4, 4)  # shared, so each compiles its jitted step once


@functools.lru_cache(maxsize=None)
def _jitted_step_from(env):
    def step_from(board_, piece, a):
        state = env.reset(jax.random.PRNGKey(0))
        state = state.replace(pipeline_state=TetrisState(board_, piece))
        return env.step(state, a)
    return jax.jit(step_from)


def env_step(env, board_, piece, a):
    """One env step from a hand-built board (step reads only pipeline_state and info["rng"])."""
    return _jitted_step_from(env)(board_, jnp.int32(piece), jnp.int32(a))


# ---------------------------------------------------------------- pieces and actions

def test_pieces_have_19_distinct_rotations_and_the_expected_masks():
    masks = [np.asarray(afterstate_features(jnp.zeros((20, 10), bool), p).mask) for p in range(7)]
    # Σ over distinct rotations of (width − piece width + 1), by hand: I 7+10, O 9, T/J/L 8+9+8+9, S/Z 8+9
    assert [int(m.sum()) for m in masks] == [17, 9, 34, 17, 17, 34, 34]
    assert [int(m.reshape(4, 10).any(1).sum()) for m in masks] == [2, 1, 4, 2, 2, 4, 4]  # 19 in all
    assert [len(ref.rotations(p)) for p in range(7)] == [2, 1, 4, 2, 2, 4, 4]
    assert tetris.num_actions(10) == 40
    assert tetris.num_features("bertsekas", 10) == 22 and tetris.num_features("dellacherie", 10) == 6


# ---------------------------------------------------------------- hand-computed boards

@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_upright_I_clears_k_lines(k):
    # rows 0..k-1 full except column 0; an upright I in column 0 clears exactly those k rows
    rows = [".#...."] * (4 - k) + [".#####"] * k if k < 4 else [".#####"] * 4
    b = board(*(["......"] * (8 - len(rows)) + rows))
    out = afterstate_features(b, jnp.int32(I))
    a = action(1, 0, 6)
    expected = np.zeros((8, 6), bool)
    expected[: 4 - k, 0] = True          # the I's cells that were not cleared, moved down
    if k < 4:
        expected[: 4 - k, 1] = True      # column 1's cells above the cleared rows, moved down
    assert int(out.lines[a]) == k
    np.testing.assert_array_equal(out.boards[a], expected)
    assert float(out.features[a, ERODED]) == k * k     # k rows × k of the I's cells in them
    assert float(out.features[a, LAND]) == 2.5          # upright I on the floor: rows 1..4, middle 2.5
    assert not bool(out.game_over[a])
    assert float(env_step(ENV_6x8, b, I, a).reward) == k


def test_hand_board_all_features():
    b = board("......",
              "......",
              "......",
              "......",
              ".#....",
              ".#..#.",
              "##.##.",
              "#..###")
    a = action(0, 4, 6)  # O in columns 4-5: heights 3 and 1, so it lands on column 4 at row 3
    d = afterstate_features(b, jnp.int32(O), "dellacherie")
    bz = afterstate_features(b, jnp.int32(O), "bertsekas")
    np.testing.assert_array_equal(d.boards[a], ref.parse(["......", "......", "......",
                                                          "....##", ".#..##", ".#..#.", "##.##.", "#..###"]))
    # landing 3 + (2+1)/2; row transitions 2+4+6+4+2; column transitions 1+3+1+1+1+3;
    # holes: column 1 row 0, column 5 rows 1-2; wells: column 0 rows 2-3 (3), column 2 row 1 (1),
    # column 5 rows 1-2 against the right wall (3)
    np.testing.assert_array_equal(d.features[a], [4.5, 0, 18, 10, 3, 7])
    heights = [2, 4, 0, 2, 5, 5]
    np.testing.assert_array_equal(bz.features[a], heights + [2, 4, 2, 3, 0] + [5, 3, 1])
    assert int(d.lines[a]) == 0 and bool(d.mask[a]) and not bool(d.game_over[a])


def test_piece_drops_from_above_and_cannot_slide_under_an_overhang():
    b = board("....", "....", "....", "#...", "#...", "#...")
    d = afterstate_features(b, jnp.int32(T), "dellacherie")
    a = action(0, 0, 4)  # T pointing down (###/.#.) rests its left arm on column 0 (height 3)
    np.testing.assert_array_equal(d.boards[a], ref.parse(["....", "....", "###.", "##..", "#...", "#..."]))
    assert float(d.features[a, HOLES]) == 5          # column 1 rows 0-1, column 2 rows 0-2
    assert float(d.features[a, LAND]) == 2 + 1.5     # lowest row 2, piece 2 tall
    flat_i = afterstate_features(jnp.zeros((6, 4), bool), jnp.int32(I))
    assert float(flat_i.features[action(0, 0, 4), LAND]) == 1.0  # flat I on the floor, before clearing


def test_masks_reject_off_board_and_missing_rotations():
    m = np.asarray(afterstate_features(jnp.zeros((20, 10), bool), jnp.int32(O)).mask).reshape(4, 10)
    assert m[0, :9].all() and not m[0, 9] and not m[1:].any()   # O: one rotation, 2 wide
    m = np.asarray(afterstate_features(jnp.zeros((20, 10), bool), jnp.int32(I)).mask).reshape(4, 10)
    assert m[0, :7].all() and not m[0, 7:].any() and m[1].all() and not m[2:].any()


# ---------------------------------------------------------------- game-over rule

def test_piece_sticking_out_is_forgiven_when_its_clears_bring_it_back():
    env = ENV_4x4
    b = board("###.", "###.", ".###", ".###")
    a = action(1, 3, 4)  # upright I lands on row 2 (rows 2..5), clears rows 2 and 3
    out = afterstate_features(b, jnp.int32(I))
    np.testing.assert_array_equal(out.boards[a], ref.parse(["...#", "...#", ".###", ".###"]))
    assert int(out.lines[a]) == 2 and not bool(out.game_over[a])
    s = env_step(env, b, I, a)
    assert float(s.done) == 0.0 and float(s.reward) == 2.0


def test_piece_left_above_the_top_after_clears_ends_the_game():
    env = ENV_4x4
    b = board("##..", "###.", ".###", ".###")
    a = action(1, 3, 4)  # rows 2..5, only row 2 clears: the I keeps a cell at row 4 >= height
    out = afterstate_features(b, jnp.int32(I))
    assert int(out.lines[a]) == 1 and bool(out.game_over[a])
    s = env_step(env, b, I, a)
    assert float(s.done) == 1.0 and float(s.reward) == 1.0  # the losing move's lines still count


def test_full_to_the_top_board_ends_the_game_for_every_placement():
    # every column reaches the top row except columns 0 and 5, one row lower: a piece cell can
    # only enter the board in those two gaps, no piece spans both, and a non-flat piece always
    # keeps a cell above the top (a lone gap filled would clear the top row and save it)
    h, w = 20, 10
    full = np.ones((h, w), bool)
    full[np.arange(h - 1), (3 * np.arange(h - 1)) % w] = False  # one gap per lower row
    full[h - 1, [0, 5]] = False
    assert full[h - 2, [0, 5]].all() and not full.all(axis=1).any()
    env = Tetris(w, h)
    step_all = jax.jit(jax.vmap(lambda b, p, a: env_step(env, b, p, a).done, in_axes=(None, None, 0)))
    for p in range(7):
        out = afterstate_features(jnp.asarray(full), jnp.int32(p))
        np.testing.assert_array_equal(out.game_over, out.mask)
        done = step_all(jnp.asarray(full), jnp.int32(p), jnp.arange(40))
        np.testing.assert_array_equal(done, 1.0)  # valid placements lose; masked ones end it too
    masked = env_step(env, jnp.zeros((h, w), bool), O, action(1, 0, w))  # O has no rotation 1
    assert float(masked.done) == 1.0 and float(masked.reward) == 0.0


# ---------------------------------------------------------------- independent reference engine

@pytest.mark.parametrize("height,width,num", [(20, 10, 1000), (12, 7, 200)])
def test_agrees_with_reference_engine_on_random_boards(height, width, num):
    rng = np.random.default_rng(height * 100 + width)
    boards = np.stack([ref.random_board(rng, height, width) for _ in range(num)])
    pieces = rng.integers(0, 7, num)
    run = jax.jit(lambda b, p: (afterstate_features_batch(b, p, "dellacherie"),
                                afterstate_features_batch(b, p, "bertsekas")))
    dell, bert = jax.device_get(run(jnp.asarray(boards), jnp.asarray(pieces, jnp.int32)))
    refs = [ref.all_placements(b, int(p)) for b, p in zip(boards, pieces)]
    want = {k: np.stack([r[k] for r in refs]) for k in refs[0]}
    np.testing.assert_array_equal(dell.mask, want["mask"])
    np.testing.assert_array_equal(dell.lines, want["lines"])
    np.testing.assert_array_equal(dell.game_over, want["game_over"])
    np.testing.assert_array_equal(dell.boards, want["boards"])
    np.testing.assert_array_equal(dell.features, want["dellacherie"])
    np.testing.assert_array_equal(bert.features, want["bertsekas"])
    assert 0 < want["game_over"].sum() < want["mask"].sum()
    if num >= 1000:  # the generator's near-full rows make every clear size 1-4 happen
        assert np.all(np.bincount(want["lines"][want["mask"]], minlength=5)[1:] > 0)


@pytest.mark.long   # an engine property over random boards; the reference-engine test stays in make test
def test_random_boards_have_no_full_row():
    b = tetris.random_boards(jax.random.PRNGKey(3), 256, 20, 10)
    assert b.shape == (256, 20, 10) and b.dtype == jnp.bool_
    assert not bool(jnp.any(jnp.all(b, axis=-1)))
    assert 0.2 < float(b.mean()) < 0.6


# ---------------------------------------------------------------- env protocol

def _rollout(env, policy_fn, num_envs, steps, carry_features=True):
    """Jitted vmap over envs of a scan of steps, as a function of ``policy_arg`` (passed to
    ``policy_fn(obs, key, policy_arg)``); it returns ((lines, done, piece, board cells)
    [num_envs, steps], alive [num_envs], final states), lines counted until the first game over."""
    def one(key, policy_arg):
        k0, key = jax.random.split(key)

        def body(carry, _):
            state, key, alive = carry
            key, k = jax.random.split(key)
            state = env.step(state, policy_fn(state.obs, k, policy_arg))
            lines = state.reward * alive
            alive = alive * (1.0 - state.done)
            if not carry_features:  # step never reads obs, so XLA may drop the feature computation
                state = state.replace(obs={"mask": state.obs["mask"]})
            return (state, key, alive), (lines, state.done, state.pipeline_state.piece,
                                         jnp.sum(state.pipeline_state.board))

        state = env.reset(k0)
        if not carry_features:
            state = state.replace(obs={"mask": state.obs["mask"]})
        (state, _, alive), out = jax.lax.scan(body, (state, key, jnp.ones(())), None, length=steps)
        return out, alive, state

    run = jax.jit(jax.vmap(one, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    return lambda policy_arg: run(keys, policy_arg)


def test_env_protocol_obs_and_brax_autoreset():
    env = Tetris(10, 20, "bertsekas")
    assert isinstance(env, Env) and env.backend == "pgjax" and env.action_size == 40
    assert env.observation_size == {"features": (40, 22), "mask": (40,)}
    policy = gibbs_policy(22)
    sample = lambda obs, k, theta: policy.sample(theta, obs, k)
    wrapped = AutoResetWrapper(EpisodeWrapper(env, 1000, 1))
    (lines, done, pieces, cells), _, final = _rollout(wrapped, sample, 64, 60)(policy.init(None))
    assert final.obs["features"].shape == (64, 40, 22) and final.obs["features"].dtype == jnp.float32
    assert final.obs["mask"].dtype == jnp.bool_ and final.done.dtype == jnp.float32
    # obs always describes the placements of the current piece on the current board
    again = afterstate_features_batch(final.pipeline_state.board, final.pipeline_state.piece, "bertsekas")
    np.testing.assert_array_equal(final.obs["features"], again.features)
    np.testing.assert_array_equal(final.obs["mask"], again.mask)
    assert float(done.sum()) >= 64  # random games last about 20 pieces
    # after a game over the wrapper restores the empty board ...
    np.testing.assert_array_equal(cells[done == 1], 0)
    # ... and the pieces keep coming from info["rng"]: uniform over the 7 tetrominoes
    counts = np.bincount(np.asarray(pieces[done == 0]).ravel(), minlength=7)
    assert scipy.stats.chisquare(counts).pvalue > 1e-4
    assert set(np.unique(lines)) <= {0.0, 1.0, 2.0, 3.0, 4.0}


def test_gibbs_sampling_never_picks_a_masked_placement():
    boards = jnp.asarray(np.stack([ref.random_board(np.random.default_rng(i), 20, 10) for i in range(200)]))
    pieces = jnp.arange(200, dtype=jnp.int32) % 7
    out = afterstate_features_batch(boards, pieces, "dellacherie")
    thetas = 3.0 * jax.random.normal(jax.random.PRNGKey(0), (200, 6))

    def draws(theta, feats, mask, key):
        return jax.vmap(lambda k: gibbs.sample(theta, feats, k, mask))(jax.random.split(key, 64))

    a = jax.jit(jax.vmap(draws))(thetas, out.features, out.mask, jax.random.split(jax.random.PRNGKey(1), 200))
    assert bool(jnp.all(jnp.take_along_axis(out.mask, a, axis=1)))
    assert int(jnp.max(a)) > 30  # rotations 3 get drawn too


# ---------------------------------------------------------------- statistics of play

# Lines per game of two uniformly random valid policies on 10 × 20 under this module's game-over
# rule, measured with the reference engine (tests/tetris_reference.py, random_policy_lines);
# reproduce with `python tests/tetris_reference.py 150000 7 placement` (0.01429 ± 0.00031) and
# `python tests/tetris_reference.py 60000 8 rotation` (0.01563 ± 0.00051). The figure quoted from
# an independent engine, about 0.016, is that of the rotation-then-column policy; uniform over
# this module's placements (which weights T/J/L's four rotations and I's upright position more)
# clears fewer. The two rules "game over before / after clears" give the same figures here: in
# 60,000 reference games no clear ever rescued a piece sticking out.
RANDOM_POLICY_REFERENCE = {"placement": (0.01429, 0.00031), "rotation": (0.01563, 0.00051)}


def _random_logits(by_rotation, mask):
    """Logits of the uniform valid-placement policy, or (``by_rotation``) of the policy drawing a
    distinct rotation uniformly and then one of its valid columns."""
    per_rotation = mask.reshape(4, -1)
    columns = per_rotation.sum(1, keepdims=True)
    logp = -jnp.log(jnp.sum(columns > 0)) - jnp.log(jnp.maximum(columns, 1))
    logits = jnp.where(by_rotation, logp, 0.0)
    return jnp.where(per_rotation, logits, -jnp.inf).reshape(-1)


@pytest.mark.long   # whole random games in both engines; the env-protocol test stays in make test
def test_random_policy_lines_per_game_matches_reference_engine():
    env = Tetris(10, 20, "bertsekas")
    sample = lambda obs, k, by_rotation: jax.random.categorical(k, _random_logits(by_rotation, obs["mask"]))
    games = 16384
    run = _rollout(env, sample, games, 48, carry_features=False)
    for policy in ("placement", "rotation"):
        (lines, _, _, _), alive, _ = run(jnp.asarray(policy == "rotation"))
        assert float(alive.sum()) == 0  # every game ended within the scan (the longest seen: 33 pieces)
        per_game = np.asarray(lines.sum(1))
        se = per_game.std(ddof=1) / np.sqrt(games)
        mean_ref, se_ref = RANDOM_POLICY_REFERENCE[policy]
        assert abs(per_game.mean() - mean_ref) < 4 * np.hypot(se, se_ref), (policy, per_game.mean(), se)
        if policy == "rotation":  # the outside figure, tolerance from this run's standard error alone
            assert abs(per_game.mean() - 0.016) < 4 * se, (per_game.mean(), se)


@pytest.mark.long   # a greedy player over whole games, about 12 s cold
def test_dellacherie_greedy_clears_at_least_035_lines_per_piece():
    pieces = 500  # the game is capped at 500 pieces (a game over earlier would count as fewer lines)
    env = Tetris(10, 20, "dellacherie")
    theta = jnp.asarray(tetris.DELLACHERIE_WEIGHTS)
    greedy = lambda obs, k, theta: gibbs.mode(theta, obs["features"], obs["mask"])
    (lines, _, _, _), alive, _ = _rollout(env, greedy, 4, pieces)(theta)
    per_piece = np.asarray(lines.sum(1)) / pieces
    assert np.all(per_piece >= 0.35), per_piece
    assert float(alive.sum()) == 4


# ---------------------------------------------------------------- misuse

def test_misuse_fails_with_clear_errors():
    with pytest.raises(ValueError, match="feature_set"):
        Tetris(feature_set="holes")
    with pytest.raises(ValueError, match="width"):
        Tetris(width=1)
    with pytest.raises(ValueError, match="height"):
        Tetris(height=40)
    with pytest.raises(ValueError, match="feature_set"):
        afterstate_features(jnp.zeros((20, 10), bool), jnp.int32(0), "bertsekas2")
    with pytest.raises(ValueError, match=r"afterstate_features: board must have rank 2"):
        afterstate_features(jnp.zeros((10,), bool), jnp.int32(0))
    with pytest.raises(ValueError, match=r"afterstate_features_batch: pieces must be \[B\] = \[3\]"):
        afterstate_features_batch(jnp.zeros((3, 20, 10), bool), jnp.zeros((4,), jnp.int32))
