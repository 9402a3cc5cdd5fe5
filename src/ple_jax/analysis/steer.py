"""How far the PLE z can steer a pretrained planner toward a simulated person, and how much of that reach the
person's inverted PLE uses.

Preference inversion can only move plans as far as the planner's conditioning lets it. This analysis separates
the two stages of the method for each person of a panel (label/people.py):

    oracle-top       z_w = z_l = f(τ_full) of one of the `top` dataset episodes the person rates highest
    oracle-bottom    the same for the `top` episodes the person rates lowest
    ple              the (z_w, z_l) inverted from the person's labels (adapt.adapt_users, frozen planner)
    ple-clean-pairs  a PLE inverted the same way from as many clean pairs: a random segment of a top episode
                     over one of a bottom episode (what the inversion finds when every winner shows the ideal)
    ple@u=…          the labels' z's at other loser weights u (SteerConfig.u_values; the paper's ablation of u)
    diffuser         the unadapted planner ε(∅)

Every condition generates plans from the same dataset start states with the same noise (paired), chained as the
labelling app's survey chains them, and is scored with the person's own utility (standardised features, as
when they labelled). `reach` = oracle-top − oracle-bottom says how strongly the planner responds to z along
that person's utility; `lift` = ple − diffuser how far the inversion moved it. A planner with a large reach and
PLE lift near zero points at the inversion or the labels (ple-clean-pairs tells which); a reach near zero at
pretraining (the planner ignores z). Where the inverted z's lie is reported along the oracle axis: position 0 at
the bottom episodes' mean z, 1 at the top's (z_w above z_l: the inversion ordered winners above losers along it).
These are scores of generated plans, open loop; executed closed-loop behaviour (`ple-jax compare --people`) can
rank the conditions differently (experiments/results/label-sim-walker-qd-cpu-s15/README.md).

    doc = steer_report(pre, episodes, people={"upright": labels, ...}, task="walker2d", cfg=SteerConfig())
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ple_jax.adapt import adapt_users, anchors_for, make_adapt
from ple_jax.analysis.latent import episode_embeddings
from ple_jax.config import AdaptConfig, SampleConfig
from ple_jax.data.labels import PreferenceLabels, WinnerLoser, to_winner_loser, user_ids
from ple_jax.errors import require
from ple_jax.evaluate.results import mean_se
from ple_jax.label.backend import make_chain_sampler, random_dataset_states
from ple_jax.label.people import panel, person_utility, standardiser
from ple_jax.pretrain import prepare_data

CONDITIONS = ("oracle-bottom", "diffuser", "ple", "ple-clean-pairs", "oracle-top")


@dataclasses.dataclass(frozen=True)
class SteerConfig:
    """top: episodes per oracle condition · plans: start states per condition (paired across conditions) ·
    chain: plans chained end to start (chain·(H−1)+1 frames, as the labelling app's survey) · seed ·
    u_values: extra PLE conditions at these loser weights u (same inverted z's, same v)."""

    top: int = 8
    plans: int = 128
    chain: int = 4
    seed: int = 0
    sample: SampleConfig = SampleConfig(n_steps=10, u=0.02, v=1.0)
    adapt: AdaptConfig = AdaptConfig(n_steps=300, batch_size=16, chunk_size=100, lr=2e-2)
    u_values: tuple[float, ...] = ()

    def validate(self) -> "SteerConfig":
        require(self.top >= 1 and self.plans >= 2 and self.chain >= 1,
                f"top must be >= 1, plans >= 2, chain >= 1; got {self.top}, {self.plans}, {self.chain}")
        require(self.plans % self.top == 0, f"plans ({self.plans}) must be a multiple of top ({self.top}): each oracle episode gets as many plans")
        require(all(u >= 0 for u in self.u_values) and len(set(self.u_values)) == len(self.u_values),
                f"u_values must be distinct and >= 0, got {list(self.u_values)}")
        self.sample.validate()
        self.adapt.validate()
        return self

    @property
    def conditions(self) -> tuple[str, ...]:
        return CONDITIONS + tuple(f"ple@u={u:g}" for u in self.u_values)


def episode_utilities(utility_fn, observations: np.ndarray, lengths: np.ndarray, horizon: int) -> np.ndarray:
    """A person's utility of each dataset episode: the mean over its non-overlapping `horizon`-step segments.
    utility_fn: obs [N, H, S] -> [N]; observations [E, L, S]; episodes shorter than horizon get NaN -> [E]."""
    e, length = observations.shape[:2]
    w = length // horizon
    segs = observations[:, : w * horizon].reshape(e, w, horizon, -1)
    util = np.asarray(utility_fn(segs.reshape(e * w, horizon, -1))).reshape(e, w)
    valid = (np.arange(w)[None, :] + 1) * horizon <= np.asarray(lengths)[:, None]
    n = valid.sum(-1)
    return np.where(n > 0, np.where(valid, util, 0.0).sum(-1) / np.maximum(n, 1), np.nan)


def draw_clean_pairs(rng: np.random.Generator, tops: list, bottoms: list, lengths: np.ndarray, horizon: int, counts, n: int) -> WinnerLoser:
    """Clean pairs per person p: counts[p] ≤ n pairs of a uniformly drawn segment of one of tops[p]'s episodes
    (winner) over one of bottoms[p]'s (loser), padded to n -> WinnerLoser [P, n]."""
    cols = [[], [], [], [], []]
    for top, bottom, c in zip(tops, bottoms, counts):
        e_w, e_l = rng.choice(top, n), rng.choice(bottom, n)
        s_w = rng.integers(0, lengths[e_w] - horizon + 1)
        s_l = rng.integers(0, lengths[e_l] - horizon + 1)
        for col, a in zip(cols, (e_w, s_w, e_l, s_l, np.arange(n) < c)):
            col.append(a)
    e_w, s_w, e_l, s_l, valid = (np.stack(c) for c in cols)
    return WinnerLoser(e_w.astype(np.int32), s_w.astype(np.int32), e_l.astype(np.int32), s_l.astype(np.int32), valid)


def _mean_se(x: np.ndarray) -> dict:
    return dict(zip(("mean", "se"), mean_se(x)[:2]))


def steer_report(pre, episodes, people: dict, task: str, cfg: SteerConfig = SteerConfig(), progress=print) -> dict:
    """people: {name: PreferenceLabels} of simulated people of `task`'s panel (names from label/people.py).
    Returns {"config", "people": {name: {conditions: {c: mean ± se}, paired: {c − diffuser}, reach, lift,
    episode_utility: {top, bottom, all}, z_distance}}} (see the module docstring)."""
    cfg = cfg.validate()
    mcfg = pre.trainer.model_cfg
    h, d_e = mcfg.horizon, mcfg.d_e
    names = list(people)
    require(bool(names), "steer_report: no people given")
    pan = panel(task)
    for name in names:  # unknown names fail here, before any work
        pan.person(name)
    obs, lengths = np.asarray(episodes.observations), np.asarray(episodes.lengths)
    require(int((lengths >= h).sum()) >= 2 * cfg.top, f"steer_report: need {2 * cfg.top} episodes of at least {h} steps, have {int((lengths >= h).sum())}")
    scaled = standardiser(pan.features, obs, lengths, h)
    prepared = prepare_data(episodes, mcfg, pre.normalizer)
    z_all = np.asarray(episode_embeddings(pre.trainer.planner, pre.params, prepared))  # [E, d_e]

    # each person's episodes ranked by their own utility: the `top` best and worst
    utils, ep_utils, tops, bottoms = [], [], [], []
    for name in names:
        utils.append(functools.partial(person_utility, pan.person(name), scaled))
        ep_utils.append(episode_utilities(utils[-1], obs, lengths, h))
        ranked = np.argsort(np.where(np.isnan(ep_utils[-1]), np.inf, ep_utils[-1]))[: int((~np.isnan(ep_utils[-1])).sum())]
        bottoms.append(ranked[: cfg.top])
        tops.append(ranked[-cfg.top:][::-1])

    # rows 0..P-1: the people's labels; rows P..2P-1: as many clean pairs (a top episode's segment over a bottom one's)
    labelled = to_winner_loser([people[nm] for nm in names])
    clean = draw_clean_pairs(np.random.default_rng([cfg.seed, 7]), tops, bottoms, lengths, h, np.asarray(labelled.valid).sum(-1),
                         labelled.valid.shape[1])
    both = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a), jnp.asarray(b)]), labelled, clean)
    progress(f"inverting {len(names)} people's PLEs and their clean-pair PLEs ({cfg.adapt.n_steps} steps)")
    adapter = make_adapt(cfg.adapt, pre.trainer.planner, pre.trainer.schedule)
    # rows keyed by stable ids of the names (a person's own row and its clean-pair row), not by their position
    ids = user_ids([*names, *(f"{nm} (clean pairs)" for nm in names)], "steer_report")
    state, _ = adapt_users(adapter, pre.params, prepared.diffused, both, jnp.asarray(ids), jax.random.PRNGKey(cfg.seed), progress=False,
                           anchors=anchors_for(cfg.adapt, pre.trainer.planner, pre.params, prepared.context))
    z_w_all, z_l_all = np.asarray(state.z_w), np.asarray(state.z_l)

    # the same start states (dataset states with at least one real step after them) and noise for every condition
    ep, t = random_dataset_states(np.random.default_rng(cfg.seed), lengths, cfg.plans)
    starts = obs[ep, t]
    generate = make_chain_sampler(pre, cfg.sample, cfg.chain)
    key = jax.random.PRNGKey(cfg.seed + 1)
    n, p_ = cfg.plans, len(names)
    u_ple, v_ple = float(cfg.sample.u), float(cfg.sample.v)
    every = lambda z: np.repeat(z[None], n, 0)

    out = {}
    for i, name in enumerate(names):
        util, ep_u, top, bottom = utils[i], ep_utils[i], tops[i], bottoms[i]
        rows = {
            "oracle-top": (np.repeat(z_all[top], n // cfg.top, 0),) * 2 + (u_ple, v_ple),
            "oracle-bottom": (np.repeat(z_all[bottom], n // cfg.top, 0),) * 2 + (u_ple, v_ple),
            "ple": (every(z_w_all[i]), every(z_l_all[i]), u_ple, v_ple),
            "ple-clean-pairs": (every(z_w_all[p_ + i]), every(z_l_all[p_ + i]), u_ple, v_ple),
            "diffuser": (np.full((n, d_e), 0.5), np.full((n, d_e), 0.5), 0.0, -1.0),
        }
        for u in cfg.u_values:
            rows[f"ple@u={u:g}"] = rows["ple"][:2] + (float(u), v_ple)
        scores = {}
        for c in cfg.conditions:
            zw, zl, u, v = rows[c]
            plans = generate(zw, zl, np.full(n, u), np.full(n, v), starts, key)
            scores[c] = util(plans)
        zt, zb = z_all[top].mean(0), z_all[bottom].mean(0)
        along = lambda z: float((z - zb) @ (zt - zb) / max(float((zt - zb) @ (zt - zb)), 1e-12))
        out[name] = {
            "conditions": {c: _mean_se(scores[c]) for c in cfg.conditions},
            "paired": {c: _mean_se(scores[c] - scores["diffuser"]) for c in cfg.conditions if c != "diffuser"},
            "reach": _mean_se(scores["oracle-top"] - scores["oracle-bottom"]),
            "lift": _mean_se(scores["ple"] - scores["diffuser"]),
            "episode_utility": {"top": float(ep_u[top].mean()), "bottom": float(ep_u[bottom].mean()), "all": float(np.nanmean(ep_u))},
            "top_episodes": top.tolist(),
            "bottom_episodes": bottom.tolist(),
            "z_distance": {"z_w_to_top": float(np.linalg.norm(z_w_all[i] - zt)), "z_w_to_bottom": float(np.linalg.norm(z_w_all[i] - zb)),
                           "z_l_to_top": float(np.linalg.norm(z_l_all[i] - zt)), "z_l_to_bottom": float(np.linalg.norm(z_l_all[i] - zb)),
                           "top_to_bottom": float(np.linalg.norm(zt - zb)), "z_w_along": along(z_w_all[i]), "z_l_along": along(z_l_all[i])},
            "z_w": z_w_all[i].tolist(),
            "z_l": z_l_all[i].tolist(),
            "z_top_episode": z_all[top[0]].tolist(),  # f(τ_full) of the person's best-rated episode
            "clean_pairs": {"z_w_along": along(z_w_all[p_ + i]), "z_l_along": along(z_l_all[p_ + i]),
                            **{k: np.asarray(getattr(clean, k)[i])[np.asarray(clean.valid[i])].tolist()
                               for k in ("episode_w", "start_w", "episode_l", "start_l")}},
        }
        r = out[name]
        progress(f"{name:>14}: reach {r['reach']['mean']:+.2f} ± {r['reach']['se']:.2f}, PLE lift {r['lift']['mean']:+.2f} ± {r['lift']['se']:.2f}; "
                 f"along the oracle axis z_w {r['z_distance']['z_w_along']:.2f}, z_l {r['z_distance']['z_l_along']:.2f}")
    return {"config": {"people": names, "conditions": list(cfg.conditions), "top": cfg.top, "plans": cfg.plans, "chain": cfg.chain, "seed": cfg.seed, "u_values": list(cfg.u_values),
                       "sample": dataclasses.asdict(cfg.sample), "adapt": dataclasses.asdict(cfg.adapt)},
            "people": out}


def clean_pair_labels(doc: dict) -> dict:
    """The clean pairs of a steer report as labels {person: PreferenceLabels} (segment 1 the winner), for
    `ple-jax compare --labels` to test closed loop what the inversion does with them."""
    out = {}
    for name, r in doc["people"].items():
        c = r["clean_pairs"]
        out[name] = PreferenceLabels(*(np.asarray(c[k], np.int32) for k in ("episode_w", "start_w", "episode_l", "start_l")),
                                     label=np.ones(len(c["episode_w"]), np.float32))
    return out


def oracle_ple(doc: dict) -> dict:
    """A PLE file (`ple_jax.ple/1` users) whose z_w = z_l = f(τ_full) of each person's best-rated dataset episode:
    `ple-jax evaluate --ple F --people-dataset D` executes the oracle condition closed loop."""
    return {name: {"z_w": r["z_top_episode"], "z_l": r["z_top_episode"], "final_loss": None, "episode": r["top_episodes"][0]}
            for name, r in doc["people"].items()}


def plot_steer(doc: dict, path: str | Path, title: str) -> None:
    """Grouped bars: each person's utility under the four conditions (mean ± s.e.), the dataset's top and
    bottom episodes' own utility as ticks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = doc["config"].get("people") or list(doc["people"])  # JSON files may hold the keys sorted
    have = doc["people"][names[0]]["conditions"]
    conditions = [c for c in CONDITIONS if c in have] + sorted((c for c in have if c not in CONDITIONS), key=lambda c: float(c.split("=")[1]))
    fig, ax = plt.subplots(figsize=(min(0.3 * len(names) * len(conditions) + 2.5, 14.0), 4.2))
    width = 0.8 / len(conditions)
    extra = [c for c in conditions if c not in CONDITIONS]
    purples = plt.get_cmap("Purples")(np.linspace(0.35, 0.95, len(extra))) if extra else []
    colours = {"oracle-bottom": "#b2182b", "diffuser": "#878787", "ple": "#2166ac", "ple-clean-pairs": "#80cdc1", "oracle-top": "#1a9850",
               **dict(zip(extra, purples))}
    for j, c in enumerate(conditions):
        m = [doc["people"][n]["conditions"][c]["mean"] for n in names]
        e = [doc["people"][n]["conditions"][c]["se"] for n in names]
        ax.bar(np.arange(len(names)) + (j - (len(conditions) - 1) / 2) * width, m, width, yerr=e, capsize=2, label=c, color=colours[c])
    for i, n in enumerate(names):
        eu = doc["people"][n]["episode_utility"]
        ax.hlines([eu["top"], eu["bottom"]], i - 0.42, i + 0.42, colors=["#1a9850", "#b2182b"], linestyles=":", linewidth=1)
    ax.axhline(0, color="k", linewidth=0.5)
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("person's own utility of generated plans (± 1 s.e.)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=min(len(conditions), 6), loc="upper center", bbox_to_anchor=(0.5, -0.1), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
