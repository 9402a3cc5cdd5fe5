"""A smaller `make demo`: the adapted planner (contrastive inversion on the simplex) must beat the unadapted one by
≥ 3 s.e. of the paired difference for a clear majority of users, every arm from the same start states and noise."""

import json

import numpy as np

from ple_jax.config import PretrainConfig
from ple_jax.demo.run import ARMS, DemoConfig, format_table, run_demo


def test_small_demo_adapted_planner_ahead_for_most_users(tmp_path):
    cfg = DemoConfig(
        out_dir=str(tmp_path / "demo"),
        episodes_per_family=6,
        eval_starts=8,
        eval_draws=1,
        pretrain=PretrainConfig(n_steps=1500, batch_size=64, chunk_size=100, checkpoint_every=1500, lr=1e-3, ema_start=500),
        select=False,  # β = adapt.beta, u = select_u[0]: the held-out selection has its own test (tests/test_select.py)
        progress=False,
    )
    results = run_demo(cfg)
    print(format_table(results))
    saved = json.loads((tmp_path / "demo" / "results.json").read_text())
    assert saved["users_ahead_3se"] == results["users_ahead_3se"] and saved["arms"] == list(ARMS)
    assert (tmp_path / "demo" / "demo.png").stat().st_size > 10_000
    assert (tmp_path / "demo" / "labels.json").is_file()
    assert results["nan_actions"] == 0
    for row in results["table"]:
        assert {"unadapted", "adapted", "oracle", "paper", "label_mean", "se_diff"} <= set(row)
        assert np.isfinite([row[k] for k in ("unadapted", "adapted", "oracle", "se_diff")]).all()
    # the planner can be steered (oracle) and the inversion finds it (adapted), each by >= 3 s.e., for a clear majority
    oracle_ok = sum(r["oracle"] - r["unadapted"] >= 3 * r["oracle_se_diff"] for r in results["table"])
    assert oracle_ok >= 3, format_table(results)
    assert results["users_ahead_3se"] >= 3, format_table(results)
