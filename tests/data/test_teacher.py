"""PT's scripted teacher: eligibility (length > H), uniform starts, the reward-sum rule, ties, nesting."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ple_jax.data.episodes import from_arrays
from ple_jax.data.teacher import scripted_teacher
from ple_jax.errors import PleInputError

H = 3


def hand_built():
    """ep0: rewards 1 (len 6) · ep1: rewards 2 (len 6) · ep2: len 3 == H (never eligible) · ep3: rewards 1 (len 5)
    · ep4: increasing rewards 0..7 (len 8), so a segment's sum depends on its start."""
    lengths = [6, 6, 3, 5, 8]
    rew = np.zeros((5, 8), np.float32)
    rew[0, :6], rew[1, :6], rew[2, :3], rew[3, :5] = 1.0, 2.0, 100.0, 1.0
    rew[4] = np.arange(8)
    obs = np.zeros((5, 8, 2), np.float32)
    return from_arrays(obs, np.zeros((5, 8, 1)), rew, lengths=lengths), rew, np.asarray(lengths)


def test_reproduces_pt_rule_on_hand_built_episodes():
    ep, rew, lengths = hand_built()
    lab = scripted_teacher(0, ep, num_queries=400, query_length=H)
    e1, s1, e2, s2, y = (np.asarray(a) for a in (lab.episode_1, lab.start_1, lab.episode_2, lab.start_2, lab.label))
    # eligibility is strict (length > H) and every start keeps the segment inside its episode
    for e, s in ((e1, s1), (e2, s2)):
        assert not np.isin(e, [2]).any()
        assert (s >= 0).all() and (s + H <= lengths[e]).all()
    # the rule, recomputed by brute force: larger true-reward sum wins, a tie goes to segment 1 (PT)
    r1 = np.array([rew[e, s : s + H].sum() for e, s in zip(e1, s1)])
    r2 = np.array([rew[e, s : s + H].sum() for e, s in zip(e2, s2)])
    np.testing.assert_array_equal(y, np.where(r1 >= r2, 1.0, 0.0))
    ties = r1 == r2
    assert ties.sum() > 20 and (r1 < r2).sum() > 20 and (r1 > r2).sum() > 20  # all three cases exercised
    # ties="equal" is PT's label_type 1: the same pairs, 0.5 on ties
    eq = scripted_teacher(0, ep, num_queries=400, query_length=H, ties="equal")
    np.testing.assert_array_equal(np.asarray(eq.episode_1), e1)
    np.testing.assert_array_equal(np.asarray(eq.label), np.where(ties, 0.5, y))


def test_all_eligible_episodes_and_starts_are_reachable_and_roughly_uniform():
    ep, _, lengths = hand_built()
    lab = scripted_teacher(1, ep, num_queries=4000, query_length=H)  # 16 chunks of one compiled call
    for e, s in ((np.asarray(lab.episode_1), np.asarray(lab.start_1)), (np.asarray(lab.episode_2), np.asarray(lab.start_2))):
        counts = np.bincount(e, minlength=5)  # uniform over the 4 eligible episodes
        assert counts[2] == 0
        np.testing.assert_allclose(counts[[0, 1, 3, 4]] / 4000, 0.25, atol=0.035)
        for k in (0, 1, 3, 4):  # starts uniform on [0, n − H] within each episode
            sc = np.bincount(s[e == k], minlength=lengths[k] - H + 1)
            assert sc.shape[0] == lengths[k] - H + 1 and (sc > 0).all()
            np.testing.assert_allclose(sc / sc.sum(), 1.0 / sc.shape[0], atol=0.06)
    # pairs are independent draws: segment 1 and segment 2 of a pair agree no more often than chance
    same = (np.asarray(lab.episode_1) == np.asarray(lab.episode_2)).mean()
    np.testing.assert_allclose(same, 0.25, atol=0.035)


def test_nested_subsets_and_determinism():
    ep, _, _ = hand_built()
    big = scripted_teacher(7, ep, num_queries=100, query_length=H)
    for n in (10, 25, 50):
        small = scripted_teacher(7, ep, num_queries=n, query_length=H)
        for a, b in zip(
            (small.episode_1, small.start_1, small.episode_2, small.start_2, small.label),
            (big.take(n).episode_1, big.take(n).start_1, big.take(n).episode_2, big.take(n).start_2, big.take(n).label),
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    again = scripted_teacher(jax.random.PRNGKey(7), ep, num_queries=100, query_length=H)
    np.testing.assert_array_equal(np.asarray(again.start_1), np.asarray(big.start_1))
    other = scripted_teacher(8, ep, num_queries=100, query_length=H)
    assert (np.asarray(other.start_1) != np.asarray(big.start_1)).any()


def test_errors():
    ep, _, _ = hand_built()
    with pytest.raises(PleInputError, match="no episode is longer than query_length=8"):
        scripted_teacher(0, ep, num_queries=5, query_length=8)
    with pytest.raises(PleInputError, match="ties"):
        scripted_teacher(0, ep, num_queries=5, query_length=H, ties="second")
