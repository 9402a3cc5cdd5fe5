"""The label file reader's refusals that plain json.loads would let through (data/labels.py load_labels)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ple_jax.data.labels import load_labels
from ple_jax.errors import PleInputError

PAIR = '{"episode_1": 0, "start_1": 0, "episode_2": 1, "start_2": 2, "label": 1.0}'
PAIR_2 = '{"episode_1": 3, "start_1": 1, "episode_2": 4, "start_2": 0, "label": 0.0}'


def _file(tmp_path, users: str, name: str = "labels.json"):
    """A label file whose "users" object is the raw JSON text `users` (so a key can be written twice)."""
    path = tmp_path / name
    path.write_text('{"format": "ple_jax.labels/1", "horizon": 8, "users": ' + users + "}")
    return path


def test_distinct_users_load(tmp_path):
    users, horizon = load_labels(_file(tmp_path, f'{{"alice": [{PAIR}], "bob": [{PAIR_2}, {PAIR}]}}'))
    assert horizon == 8 and list(users) == ["alice", "bob"]
    np.testing.assert_array_equal(np.asarray(users["bob"].episode_1), [3, 0])


def test_a_user_name_given_twice_is_refused_naming_file_and_name(tmp_path):
    # json.loads alone keeps the second "alice" and drops the first one's pairs without a word
    path = _file(tmp_path, f'{{"alice": [{PAIR}], "bob": [{PAIR}], "alice": [{PAIR_2}]}}')
    with pytest.raises(PleInputError, match=re.escape(f"{path}: users: user name 'alice' appears more than once")):
        load_labels(path)


def test_an_empty_user_name_is_refused_naming_the_file(tmp_path):
    for raw in ('""', '"  "'):
        path = _file(tmp_path, f'{{"alice": [{PAIR}], {raw}: [{PAIR_2}]}}', f"empty{len(raw)}.json")
        with pytest.raises(PleInputError, match=re.escape(f"{path}: users: a user name is empty ({raw[1:-1]!r})")):
            load_labels(path)


def test_a_pair_field_given_twice_is_refused(tmp_path):
    twice = PAIR[:-1] + ', "label": 0.0}'  # the pair's label written twice, 1.0 then 0.0
    path = _file(tmp_path, f'{{"alice": [{PAIR_2}, {twice}]}}')
    with pytest.raises(PleInputError, match=re.escape(f"{path}: users.alice[1]: key 'label' appears more than once")):
        load_labels(path)
