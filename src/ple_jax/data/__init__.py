"""Offline data: padded episodes, normalisers, segment sampling, preference labels."""

from ple_jax.data.episodes import Episodes, from_arrays, validate_episodes
from ple_jax.data.labels import PreferenceLabels, load_labels, save_labels
from ple_jax.data.normalization import Normalizer, fit_normalizer

__all__ = [
    "Episodes",
    "from_arrays",
    "validate_episodes",
    "PreferenceLabels",
    "load_labels",
    "save_labels",
    "Normalizer",
    "fit_normalizer",
]
