"""A checkpoint, the dataset it was trained on and PT's scripted teacher's labels over it: the set-up shared by the
efficacy scripts (experiments/efficacy/oracle_ple.py, restarts.py), drawn as `ple-jax compare --teacher-seed S
--teacher-queries Q --n-query N` draws its labels.

    ap = argparse.ArgumentParser(); teacher_arguments(ap); run = load_teacher_run(ap.parse_args())
    run.pre, run.episodes, run.prepared, run.anchors [E, d_e], run.labels (PreferenceLabels, N pairs)
"""

from __future__ import annotations

import argparse
from typing import Any, NamedTuple

from ple_jax.adapt import dataset_anchors
from ple_jax.data.d4rl import load_d4rl
from ple_jax.data.labels import PreferenceLabels
from ple_jax.data.teacher import scripted_teacher
from ple_jax.pretrain import Pretrained, load_pretrained, prepare_data


class TeacherRun(NamedTuple):
    pre: Pretrained
    episodes: Any  # data.episodes.Episodes of the dataset [E, L, ...]
    prepared: Any  # pretrain.prepare_data's normalised arrays (diffused [E, L, D], context)
    anchors: Any  # [E, d_e]: every episode's f(τ_full) (the simplex space's anchors)
    labels: PreferenceLabels  # the teacher's first n_query pairs


def teacher_arguments(ap: argparse.ArgumentParser) -> None:
    """--checkpoint, --dataset, --teacher-seed, --teacher-queries, --n-query (compare's spelling and defaults)."""
    ap.add_argument("--checkpoint", required=True, help="a pretraining run")
    ap.add_argument("--dataset", required=True, help="the D4RL-layout file it was trained on")
    ap.add_argument("--teacher-seed", type=int, default=0)
    ap.add_argument("--teacher-queries", type=int, default=100)
    ap.add_argument("--n-query", type=int, default=50, help="the teacher's first N pairs (nested, as compare's --n-query)")


def load_teacher_run(a: argparse.Namespace) -> TeacherRun:
    """The parsed teacher_arguments -> the loaded run (latest checkpoint), its data and the teacher's labels."""
    pre = load_pretrained(a.checkpoint)
    h = pre.trainer.model_cfg.horizon
    episodes = load_d4rl(a.dataset, horizon=h)[0].episodes
    prepared = prepare_data(episodes, pre.trainer.model_cfg, pre.normalizer)
    anchors = dataset_anchors(pre.trainer.planner, pre.params, prepared.context)
    labels = scripted_teacher(a.teacher_seed, episodes, a.teacher_queries, h).take(a.n_query)
    return TeacherRun(pre, episodes, prepared, anchors, labels)
