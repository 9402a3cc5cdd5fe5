"""steer: how far z moves the planner's plans toward each simulated person (analysis/steer.py), open loop
(`ple-jax steer` parses its flags).

    doc = steer(SteerPeopleConfig(checkpoint=run, dataset=data, labels=people_json, out=out))

Writes <out>/steer.json, <out>/steer.png, <out>/clean-pairs.json (labels) and <out>/oracle-ple.json (a PLE file).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ple_jax.adapt.io import PLE_FORMAT
from ple_jax.analysis.steer import SteerConfig, clean_pair_labels, oracle_ple, plot_steer, steer_report
from ple_jax.checkpoint import write_json_atomic
from ple_jax.data.episodes import dataset_identity
from ple_jax.data.labels import load_labels, save_labels, validate_labels
from ple_jax.data.scores import task_name
from ple_jax.data.sources import dataset_stem, load_dataset, resolve_dataset
from ple_jax.errors import require
from ple_jax.experiments.configs import SteerPeopleConfig
from ple_jax.pretrain import load_pretrained


def steer(c: SteerPeopleConfig) -> dict:
    """analysis.steer_report for each simulated person of c.labels; writes <out>/steer.json, steer.png, clean-pairs.json and
    oracle-ple.json -> steer.json's document."""
    resolve_dataset(c.dataset)  # a missing dataset stops here, before the checkpoint loads
    require(Path(c.labels).is_file(), f"{c.labels}: labels file not found")
    task = task_name(dataset_stem(c.dataset)) if c.task == "auto" else c.task
    cfg = SteerConfig(top=c.top, plans=c.plans, chain=c.chain, seed=c.seed, sample=c.sample, adapt=c.adapt, u_values=c.u_values).validate()
    t0 = time.time()
    pre = load_pretrained(c.checkpoint, c.step)
    h = pre.trainer.model_cfg.horizon
    d4rl, _ = load_dataset(c.dataset, h)
    people, label_h = load_labels(c.labels)
    require(label_h == h, f"{c.labels}: labels of horizon {label_h}, the checkpoint's horizon is {h}")
    for name, lab in people.items():
        validate_labels(lab, np.asarray(d4rl.episodes.lengths), h, f"{c.labels} ({name})")
    doc = steer_report(pre, d4rl.episodes, people, task, cfg)
    doc.update(format="ple_jax.steer/1", task=task, checkpoint=str(c.checkpoint), checkpoint_step=pre.step,
               dataset=str(c.dataset), labels=str(c.labels), seconds=time.time() - t0)
    out = Path(c.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "steer.json", doc)
    save_labels(out / "clean-pairs.json", clean_pair_labels(doc), h, dataset={"path": str(c.dataset), **dataset_identity(d4rl.episodes)})
    write_json_atomic(out / "oracle-ple.json", {"format": PLE_FORMAT, "checkpoint": str(c.checkpoint), "checkpoint_step": pre.step,
                                                "source": "ple-jax steer: f(τ_full) of each person's best-rated episode", "users": oracle_ple(doc)})
    plot_steer(doc, out / "steer.png", f"{dataset_stem(c.dataset)}, checkpoint step {pre.step}: {c.plans} paired plans per bar "
               f"(oracle: f(τ_full) of each person's top / bottom {c.top} episodes; dotted: those episodes' own utility)")
    print(f"{'person':<14} " + " ".join(f"{k:>14}" for k in cfg.conditions) + f" {'reach':>14} {'PLE lift':>14}")
    for name, r in doc["people"].items():
        cells = [r["conditions"][k] for k in cfg.conditions] + [r["reach"], r["lift"]]
        print(f"{name:<14} " + " ".join(f"{x['mean']:>+7.2f} ± {x['se']:.2f}" for x in cells))
    print(f"-> {out}/steer.json, {out}/steer.png, {out}/clean-pairs.json (the clean pairs as labels, for `ple-jax compare --labels`), "
          f"{out}/oracle-ple.json (each person's best episode's z, for `ple-jax evaluate --ple --people-dataset`)")
    return doc
