"""Normalized score with D4RL's reference returns, our own references, and clear errors."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ple_jax.data.scores import D4RL_REFERENCES, d4rl_reference, normalized_score, reference_from_returns
from ple_jax.errors import PleInputError


def test_d4rl_reference_returns_are_the_published_ones():
    got = {k: (v.random, v.expert) for k, v in D4RL_REFERENCES.items()}
    assert got == {
        "hopper": (-20.272305, 3234.3),
        "halfcheetah": (-280.178953, 12135.0),
        "walker2d": (1.629008, 4592.3),
    }


@pytest.mark.parametrize("task", ["hopper", "halfcheetah", "walker2d"])
def test_random_scores_zero_expert_scores_hundred(task):
    ref = D4RL_REFERENCES[task]
    mid = (ref.random + ref.expert) / 2
    np.testing.assert_allclose(np.asarray(normalized_score([ref.random, mid, ref.expert], task=task)), [0.0, 50.0, 100.0], atol=1e-3)


def test_dataset_and_env_names_resolve_and_a_worked_value():
    for name in ("hopper-medium-expert-v2", "Hopper-v5", "HOPPER"):
        assert d4rl_reference(name) is D4RL_REFERENCES["hopper"]
    assert d4rl_reference("half_cheetah-medium-replay-v2") is D4RL_REFERENCES["halfcheetah"]
    # 100 · (3000 − 1.629008) / (4592.3 − 1.629008) = 65.3148...
    np.testing.assert_allclose(float(normalized_score(3000.0, task="walker2d-medium-replay-v2")), 65.31485, rtol=1e-5)


def test_unknown_task_lists_known_ones():
    with pytest.raises(PleInputError) as err:
        normalized_score(1.0, task="ant-medium-v2")
    msg = str(err.value)
    assert "'ant-medium-v2'" in msg and all(t in msg for t in ("hopper", "halfcheetah", "walker2d"))


def test_measured_reference_and_argument_rules():
    ref = reference_from_returns([10.0, 30.0], [210.0, 190.0, 200.0])
    assert (ref.random, ref.expert, ref.source) == (20.0, 200.0, "measured")
    np.testing.assert_allclose(np.asarray(normalized_score([20.0, 110.0, 200.0], reference=ref)), [0.0, 50.0, 100.0], atol=1e-4)
    # jitted with the reference bound equals eager
    f = jax.jit(lambda r: normalized_score(r, reference=ref))
    np.testing.assert_allclose(np.asarray(f(np.array([65.0]))), np.asarray(normalized_score([65.0], reference=ref)))
    with pytest.raises(PleInputError, match="exceed"):
        reference_from_returns([5.0], [1.0])
    with pytest.raises(PleInputError, match="exactly one"):
        normalized_score(1.0)
    with pytest.raises(PleInputError, match="exactly one"):
        normalized_score(1.0, task="hopper", reference=ref)
