"""The methods by name: `METHODS[name](**config)` builds one (baselines/methods.py), `get_method` and
`adapt` are the one-call entries. The registry sits above the method classes, which sit above the
protocol (base.py): base.py never imports this module or methods.py.

    "ple"       preference inversion (ours)
    "diffuser"  the pretrained planner, unadapted
    "guided"    Bradley–Terry reward model + classifier guidance
    "dpo"       Diffusion-DPO, full finetuning
    "lora"      the same DPO loss on rank-8 LoRA adapters
    "pt_iql"    Preference Transformer rewards + IQL
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ple_jax.baselines.base import BaselineData, Method, make_data
from ple_jax.baselines.methods import DiffuserMethod, DPOMethod, GuidedMethod, LoRAMethod, PLEMethod, PTIQLMethod
from ple_jax.data.episodes import Episodes
from ple_jax.data.labels import PreferenceLabels, WinnerLoser, to_winner_loser
from ple_jax.data.labels import user_ids as ids_of
from ple_jax.errors import require
from ple_jax.types import Array, PRNGKey

METHOD_NAMES = ("ple", "diffuser", "guided", "dpo", "lora", "pt_iql")

METHODS: dict[str, Callable[..., Method]] = {
    "ple": PLEMethod,
    "diffuser": DiffuserMethod,
    "guided": GuidedMethod,
    "dpo": DPOMethod,
    "lora": LoRAMethod,
    "pt_iql": PTIQLMethod,
}


def get_method(method: str | Method, **cfg) -> Method:
    """A Method from its name (with config keywords) or the Method itself."""
    if isinstance(method, str):
        require(method in METHODS, f"unknown method {method!r}; known methods: {', '.join(METHODS)}")
        return METHODS[method](**cfg)
    require(not cfg, "config keywords are only accepted with a method name")
    return method


def as_pairs(labels: WinnerLoser | list[PreferenceLabels] | dict[str, PreferenceLabels]) -> WinnerLoser:
    """WinnerLoser [U, N] from a WinnerLoser, a list of per-user labels, or {user: labels}."""
    if isinstance(labels, WinnerLoser):
        return labels
    if isinstance(labels, dict):
        labels = list(labels.values())
    require(isinstance(labels, list) and all(isinstance(l, PreferenceLabels) for l in labels),
            "labels must be a WinnerLoser, a list of PreferenceLabels or {user: PreferenceLabels}")
    return to_winner_loser(labels)


def adapt(method: str | Method, pre: Any, labels, key: PRNGKey, *, data: BaselineData | Episodes, user_ids: Array | None = None,
          **cfg) -> Any:
    """Adapt every user of `labels` with one method -> state (leaves [U, ...]).

    pre: pretrain.Pretrained · labels: WinnerLoser [U, N], [PreferenceLabels] or {user: PreferenceLabels} ·
    data: the dataset the labels index (BaselineData, or Episodes to be normalised here) ·
    user_ids [U]: each user's stable id (default: data.labels.user_ids of the names of a {user: labels}
    dict, else the row) · cfg: the method's config keywords (e.g. dpo=DPOConfig(n_steps=500)).
    """
    m = get_method(method, **cfg)
    if isinstance(data, Episodes):
        data = make_data(pre, data)
    if user_ids is None and isinstance(labels, dict):
        user_ids = ids_of(list(labels))
    pairs = as_pairs(labels)
    counts = np.asarray(pairs.valid).sum(-1)
    require(bool((counts > 0).all()), f"labels: users {np.flatnonzero(counts == 0)[:5].tolist()} have no decided pair (all ties or none)")
    return m.adapt(pre, data, pairs, key, user_ids)


__all__ = ["METHOD_NAMES", "METHODS", "adapt", "as_pairs", "get_method"]
