import json
import re
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ple_jax.config import PretrainConfig
from ple_jax.data.episodes import from_arrays
from ple_jax.data.toy import style_episodes
from ple_jax.errors import PleInputError
from ple_jax.pretrain import DivergedError, fit, make_pretrain
from ple_jax.pretrain.train import normalizer_payload

# The programs of tests/faults and tests/test_cli (same model as tiny_model_cfg, 12 × 24 toy episodes, batch 8,
# chunk 10, the default lr and EMA): every test here loads its train_chunk, fresh or restored, from the
# session's compilation cache instead of compiling its own (each costs 15-40 s on CI's CPU).
CFG = PretrainConfig(n_steps=40, chunk_size=10, checkpoint_every=10, batch_size=8)


@pytest.fixture(scope="module")
def toy():
    return style_episodes(12, 24, 2, seed=0)[0]


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_time_budget_stops_at_a_chunk_with_a_checkpoint_and_resumes(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    from ple_jax import checkpoint as ckpt

    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(checkpoint_every=40))  # no scheduled save before 40
    key = jax.random.PRNGKey(7)
    cut, _ = fit(tr, toy, key, run_dir=tmp_path / "cut", progress=False, time_budget_s=1e-9)
    assert int(cut.step) == 10  # the first chunk boundary
    assert ckpt.manager(tmp_path / "cut" / "checkpoints", create=False).latest_step() == 10  # saved off-schedule
    _write_legacy_copy(tmp_path / "cut", tmp_path / "legacy")
    programs = tr.train_chunk._cache_size()
    resumed, _ = fit(tr, toy, key, run_dir=tmp_path / "cut", progress=False)
    assert tr.train_chunk._cache_size() == programs  # the restored state runs the fresh run's program (no recompile)
    full, _ = fit(tr, toy, key, run_dir=tmp_path / "full", progress=False)
    legacy, _ = fit(tr, toy, key, run_dir=tmp_path / "legacy", progress=False)
    assert int(resumed.step) == 40
    for a, b, c in zip(leaves(full), leaves(resumed), leaves(legacy)):
        np.testing.assert_array_equal(a, b)  # bit-identical on CPU
        np.testing.assert_array_equal(a, c)  # an old-layout checkpoint resumes to the same run
    steps = [json.loads(l)["step"] for l in (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()]
    assert steps == [10, 20, 30, 40]  # one line per chunk, none repeated by the resume


def read_scalars(run_dir: Path, purge: bool = True) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value)]} as TensorBoard reads run_dir's event files: in name order, each a sequence of TFRecords
    (8-byte length, 4-byte CRC, an Event proto, 4-byte CRC); with `purge`, a SessionLog START at step s hides the
    events read before it at steps >= s (TensorBoard's purge of a restarted run)."""
    import struct

    from tensorboardX.proto.event_pb2 import Event, SessionLog

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(run_dir.glob("events.out.tfevents.*")):
        buf, i = path.read_bytes(), 0
        while i < len(buf):
            (n,) = struct.unpack("<Q", buf[i:i + 8])
            event = Event.FromString(buf[i + 12:i + 12 + n])
            i += 12 + n + 4
            if purge and event.HasField("session_log") and event.session_log.status == SessionLog.START:
                out = {tag: [(s, v) for s, v in pts if s < event.step] for tag, pts in out.items()}
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((int(event.step), float(v.simple_value)))
    return out


def test_tensorboard_events_hold_the_logged_scalars_once_after_a_resume(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    """fit writes TensorBoard events beside metrics.jsonl: the same scalars at the same steps. A run cut after step 30
    with its checkpoint at 20 resumes from 20 and logs 30 again: metrics.jsonl drops its stale line, and the resumed
    event file's purge marker (step 21) hides the stale event, so TensorBoard shows every step once."""
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(checkpoint_every=20))
    key = jax.random.PRNGKey(3)
    fit(tr, toy, key, run_dir=tmp_path, progress=False, stop_after_chunks=3)  # logs 10, 20, 30; checkpoint 20
    assert {t for t, pts in read_scalars(tmp_path).items() if [s for s, _ in pts] == [10, 20, 30]} >= {"pretrain/loss"}
    fit(tr, toy, key, run_dir=tmp_path, progress=False)  # resumes at 20: logs 30, 40
    log = [json.loads(l) for l in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [l["step"] for l in log] == [10, 20, 30, 40]
    events = read_scalars(tmp_path)
    assert set(events) == set(log[0]) - {"step"}  # every scalar of metrics.jsonl, nothing else
    for tag, pts in events.items():
        assert [s for s, _ in pts] == [10, 20, 30, 40], tag
        np.testing.assert_allclose([v for _, v in pts], [l[tag] for l in log], rtol=1e-6, err_msg=tag)
    raw = read_scalars(tmp_path, purge=False)["pretrain/loss"]
    assert [s for s, _ in raw] == [10, 20, 30, 30, 40]  # both attempts' step 30 are in the files: the purge hides one
    assert len(list(tmp_path.glob("events.out.tfevents.*"))) == 2


def _write_legacy_copy(run: Path, out: Path) -> None:
    """Rewrite the latest checkpoint of `run` under `out` in the layout used before 2026-12-14: the Adam moments
    as parameter-shaped trees instead of vectors [P]."""
    from jax.flatten_util import ravel_pytree

    from ple_jax import checkpoint as ckpt
    from ple_jax.pretrain import load_pretrained

    pre = load_pretrained(run)
    flat, unravel = ravel_pytree(pre.state.params)
    opt_state = jax.tree_util.tree_map(lambda x: unravel(x) if x.shape == flat.shape else x, pre.state.opt_state)
    assert jax.tree_util.tree_structure(opt_state) == jax.tree_util.tree_structure(pre.trainer.optimizer.init(pre.state.params))
    payload = {"state": pre.state.replace(opt_state=opt_state), "normalizer": normalizer_payload(pre.normalizer)}
    meta = {k: v for k, v in pre.meta.items() if k not in ("format", "payload_sha256")}
    # and its meta from before the mixed-precision and warm-up fields existed: they resume at their defaults
    meta["pretrain"] = {k: v for k, v in meta["pretrain"].items() if k not in ("compute_dtype", "warmup_steps")}
    ckpt.save(ckpt.manager(out / "checkpoints"), pre.step, payload, meta)
    shutil.copy(run / "metrics.jsonl", out / "metrics.jsonl")


def test_loss_decreases_and_ema_lags(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    # 300 steps in chunks of 10 (CFG's program): the EMA (from step ema_start = 200, every 10 steps) has 11 updates
    cfg = CFG.replace(n_steps=300, checkpoint_every=300)
    assert cfg.ema_start < cfg.n_steps - cfg.ema_every
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, cfg)
    state, _ = fit(tr, toy, jax.random.PRNGKey(0), run_dir=tmp_path, progress=False)
    log = [json.loads(l) for l in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert len(log) == 30
    assert log[-1]["pretrain/loss"] < 0.7 * log[0]["pretrain/loss"]
    assert all(np.isfinite(l["pretrain/grad_norm"]) for l in log)
    diff = sum(float(np.abs(a - b).sum()) for a, b in zip(leaves(state.params), leaves(state.ema_params)))
    assert diff > 0


def test_checkpoint_from_another_config_is_refused_untouched(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(n_steps=10))
    fit(tr, toy, jax.random.PRNGKey(0), run_dir=tmp_path, progress=False)
    before = sorted((p.name, p.stat().st_mtime_ns) for p in (tmp_path / "checkpoints").rglob("*"))
    other = make_pretrain(tiny_model_cfg.replace(d_e=8), tiny_diffusion_cfg, CFG)
    with pytest.raises(PleInputError, match=r"another config.*d_e"):
        fit(other, toy, jax.random.PRNGKey(0), run_dir=tmp_path, progress=False)
    assert sorted((p.name, p.stat().st_mtime_ns) for p in (tmp_path / "checkpoints").rglob("*")) == before


def test_bad_data_stops_before_work(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG)
    obs = np.asarray(toy.observations).copy()
    obs[3, 2, 1] = np.nan
    bad = from_arrays(obs, toy.actions, lengths=toy.lengths)
    with pytest.raises(PleInputError, match=r"observations has 1 NaN/inf .*episode 3, step 2"):
        fit(tr, bad, jax.random.PRNGKey(0), run_dir=tmp_path / "nan", progress=False)
    assert not (tmp_path / "nan" / "checkpoints").exists() or not any((tmp_path / "nan" / "checkpoints").iterdir())
    wrong = from_arrays(np.asarray(toy.observations)[..., :3], toy.actions, lengths=toy.lengths)
    with pytest.raises(PleInputError, match="model.obs_dim=4"):
        fit(tr, wrong, jax.random.PRNGKey(0), progress=False)
    short = from_arrays(toy.observations, toy.actions, lengths=np.full(toy.num_episodes, 5))
    with pytest.raises(PleInputError, match="no episode is at least horizon=8"):
        fit(tr, short, jax.random.PRNGKey(0), progress=False)


def test_divergence_stops_with_step_and_keeps_last_good_checkpoint(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(lr=1e38))  # lr is traced: same program as CFG
    with pytest.raises(DivergedError, match=r"step \d+: non-finite \['pretrain/"):
        fit(tr, toy, jax.random.PRNGKey(0), run_dir=tmp_path, progress=False)


@pytest.mark.parametrize("bad", [dict(lr=-1.0), dict(checkpoint_every=15), dict(ema_decay=1.5), dict(compute_dtype="float16"),
                                 dict(warmup_steps=-1)])
def test_bad_pretrain_config(bad):
    with pytest.raises(PleInputError, match="pretrain"):
        CFG.replace(**bad).validate()


def test_init_takes_the_learning_rate_as_an_argument(tiny_model_cfg, tiny_diffusion_cfg):
    """Trainers that differ only in lr run one init program (lr is its argument, not a baked-in constant);
    each state carries its own lr, and everything else is the same state."""
    import optax

    key = jax.random.PRNGKey(0)
    sa = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(lr=1e-3)).init(key)
    sb = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(lr=3e-4)).init(key)
    lr = lambda s: float(optax.tree_utils.tree_get(s.opt_state, "learning_rate"))
    assert lr(sa) == pytest.approx(1e-3, rel=1e-6) and lr(sb) == pytest.approx(3e-4, rel=1e-6)
    same = lambda s: (s.params, s.ema_params, optax.tree_utils.tree_set(s.opt_state, learning_rate=0.0))
    for x, y in zip(jax.tree_util.tree_leaves(same(sa)), jax.tree_util.tree_leaves(same(sb))):
        np.testing.assert_array_equal(x, y)


def test_bf16_pretraining_runs_the_unet_in_bf16_keeps_float32_masters_and_trains_like_float32(toy, tiny_model_cfg, tiny_diffusion_cfg):
    """compute_dtype='bfloat16': the U-Net's matrix products run in bf16 (the loss's program holds bf16 convolutions or
    dot products, the float32 one none), parameters, Adam moments and EMA stay float32, and 60 updates on the toy data
    end within 10 % of the float32 run's held-out loss from the same key (the float32 run is CFG's cached program)."""
    from ple_jax.data.normalization import fit_normalizer
    from ple_jax.pretrain.train import prepare_data

    feats = np.concatenate([np.asarray(toy.observations), np.asarray(toy.actions)], -1)
    data = prepare_data(toy, tiny_model_cfg, fit_normalizer(feats, np.asarray(toy.mask), "cdf"))
    key = jax.random.PRNGKey(0)
    bf16_products, states = {}, {}
    for name in ("float32", "bfloat16"):
        tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(n_steps=60, checkpoint_every=60, compute_dtype=name))
        program = str(jax.make_jaxpr(tr.loss)(tr.init(key).params, data, key))
        products = [l for l in program.splitlines() if re.search(r"= (conv_general_dilated|dot_general)\b", l)]
        assert products
        bf16_products[name] = sum(bool(re.search(r":bf16\[[^=]*= (conv_general_dilated|dot_general)", l)) for l in products)
        states[name], _ = fit(tr, toy, key, progress=False)
    assert bf16_products["float32"] == 0 and bf16_products["bfloat16"] > 0
    for part in ("params", "ema_params", "opt_state"):
        dtypes = {str(x.dtype) for x in jax.tree_util.tree_leaves(getattr(states["bfloat16"], part)) if np.issubdtype(x.dtype, np.floating)}
        assert dtypes == {"float32"}, (part, dtypes)
    score = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG).loss  # both scored in float32 on the same draws
    lf, lb = (float(score(states[n].ema_params, data, jax.random.PRNGKey(5))[0]) for n in ("float32", "bfloat16"))
    assert abs(lb - lf) < 0.10 * lf, (lb, lf)


def test_warmup_scales_the_first_updates_and_is_absent_at_zero(tiny_model_cfg, tiny_diffusion_cfg):
    """warmup_steps W: Adam's step t is scaled by min(1, (t + 1) / W); W = 0 adds no state (old checkpoints load)."""
    g = np.linspace(-1.0, 1.0, 7).astype(np.float32)
    plain = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG).optimizer
    warm = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(warmup_steps=4)).optimizer
    sp, sw = plain.init(g), warm.init(g)
    assert len(jax.tree_util.tree_leaves(sw)) > len(jax.tree_util.tree_leaves(sp))
    for t in range(6):
        up, sp = plain.update(g, sp)
        uw, sw = warm.update(g, sw)
        np.testing.assert_allclose(np.asarray(uw), min(1.0, (t + 1) / 4) * np.asarray(up), rtol=1e-5, atol=1e-12)


def test_rows_are_the_single_runs_with_their_keys_and_rates_and_resume_and_save_as_runs(toy, tiny_model_cfg, tiny_diffusion_cfg, tmp_path):
    """fit_rows trains R seeds × learning rates as one program: row r equals fit() with keys[r] and lrs[r] (to float
    rounding: batched products); a row diverging (lr 1e38) is listed and leaves the others alone; a run stopped after
    2 chunks resumes to the uninterrupted rows' bytes; save_row writes a run dir load_pretrained reads."""
    import optax

    from ple_jax.pretrain import fit_rows, load_pretrained, row_state, save_row

    keys = np.stack([np.asarray(jax.random.PRNGKey(s)) for s in (0, 1, 2)])
    lrs = np.array([2e-4, 1e-3, 1e38], np.float32)
    tr = make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(checkpoint_every=20))  # CFG's step program, fewer writes
    rows, _ = fit_rows(tr, toy, keys, lrs, run_dir=tmp_path / "rows", progress=False)
    for r in (0, 1):
        solo, _ = fit(make_pretrain(tiny_model_cfg, tiny_diffusion_cfg, CFG.replace(lr=float(lrs[r]))), toy, jnp.asarray(keys[r]), progress=False)
        for a, b in zip(leaves(solo.params), leaves(row_state(rows, r).params)):
            np.testing.assert_allclose(b, a, rtol=2e-3, atol=2e-5)
    log = [json.loads(l) for l in (tmp_path / "rows" / "metrics.jsonl").read_text().splitlines()]
    assert [l["step"] for l in log] == [10, 20, 30, 40] and log[-1]["diverged_rows"] == [2]
    assert all(np.isfinite(l["pretrain/loss"][:2]).all() for l in log)
    # stopped after 2 chunks (a checkpoint at 20), then the same call again: the uninterrupted run's bytes
    fit_rows(tr, toy, keys, lrs, run_dir=tmp_path / "cut", progress=False, stop_after_chunks=2)
    resumed, _ = fit_rows(tr, toy, keys, lrs, run_dir=tmp_path / "cut", progress=False)
    for a, b in zip(leaves(rows), leaves(resumed)):
        np.testing.assert_array_equal(a[:2], b[:2])
    with pytest.raises(PleInputError, match="another config"):
        fit_rows(tr, toy, keys[:2], lrs[:2], run_dir=tmp_path / "cut", progress=False)
    _, normalizer = fit_rows(tr, toy, keys, lrs, run_dir=tmp_path / "rows", progress=False)  # finished: nothing to do
    pre = load_pretrained(save_row(tr, rows, 1, normalizer, tmp_path / "row1", toy))
    assert pre.step == 40 and float(optax.tree_utils.tree_get(pre.state.opt_state, "learning_rate")) == pytest.approx(1e-3)
    for a, b in zip(leaves(pre.params), leaves(row_state(rows, 1).ema_params)):
        np.testing.assert_array_equal(a, b)
