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
    recorded_datasets,
    run_meta,
    stored_dataset,
)
from ple_jax.pretrain.rows import fit_rows, row_state, save_row

__all__ = ["DivergedError", "PretrainData", "Pretrainer", "TrainState", "fit", "make_pretrain", "prepare_data", "Pretrained", "load_pretrained", "recorded_datasets", "run_meta", "stored_dataset", "fit_rows", "row_state", "save_row"]
