"""Reward-free pretraining with a learned PLE placeholder."""

from ple_jax.pretrain.train import (
    DivergedError,
    PretrainData,
    Pretrainer,
    TrainState,
    fit,
    make_pretrain,
    prepare_data,
    Pretrained,
    load_pretrained,
    run_meta,
)

__all__ = ["DivergedError", "PretrainData", "Pretrainer", "TrainState", "fit", "make_pretrain", "prepare_data", "Pretrained", "load_pretrained", "run_meta"]
