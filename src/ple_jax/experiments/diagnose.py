"""diagnose_run: why a PLE does or does not move a planner (analysis/diagnose.py) on a checkpoint, a dataset and a label
file (`ple-jax diagnose` parses its flags). Writes <out>/diagnose.json and <out>/diagnose.png.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ple_jax.adapt.io import load_ple
from ple_jax.analysis.diagnose import diagnose, plot_diagnosis
from ple_jax.checkpoint import write_json_atomic
from ple_jax.data.labels import load_labels, validate_labels
from ple_jax.data.sources import load_dataset
from ple_jax.errors import require
from ple_jax.experiments.configs import DiagnoseRunConfig
from ple_jax.pretrain import load_pretrained, prepare_data


def diagnose_run(c: DiagnoseRunConfig) -> dict:
    """analysis.diagnose on the checkpoint, dataset and labels; writes <out>/diagnose.json and diagnose.png -> the document."""
    cfg = c.config.validate()
    pre = load_pretrained(c.checkpoint, c.step)
    mcfg = pre.trainer.model_cfg
    episodes = load_dataset(c.dataset, mcfg.horizon)[0].episodes
    labels = None
    if c.labels is not None:
        require(Path(c.labels).is_file(), f"{c.labels}: label file not found")
        labels, horizon = load_labels(c.labels)
        require(horizon == mcfg.horizon, f"{c.labels}: horizon {horizon} but the checkpoint's model.horizon is {mcfg.horizon}")
        for name, lab in labels.items():
            validate_labels(lab, np.asarray(episodes.lengths), horizon, f"{c.labels} users.{name}")
    oracle = None
    if c.oracle_ple is not None:
        oracle = {n: zw for n, (zw, _) in load_ple(c.oracle_ple, mcfg.d_e).items()}
    prepared = prepare_data(episodes, mcfg, pre.normalizer)
    doc = diagnose(pre, prepared, labels, cfg, oracle)
    doc.update(checkpoint=str(c.checkpoint), checkpoint_step=pre.step, dataset=str(c.dataset), labels=None if c.labels is None else str(c.labels))
    c.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(c.out / "diagnose.json", doc)
    plot_diagnosis(doc, c.out / "diagnose.png")
    for b in doc["use_of_z"]:
        print(f"k {b['k_low']:>3}-{b['k_high']:<3}  matched {b['matched']:.4f}  shuffled {b['shuffled']:.4f}  null {b['null']:.4f}  "
              f"shuffled-matched {b['shuffled_minus_matched']:+.4f} ± {b['shuffled_minus_matched_se']:.4f}")
    for r in doc["inversion"]:
        acc = "n/a" if r["heldout_accuracy"] is None else f"{r['heldout_accuracy']:.2f}"
        print(f"{r['user']:<14} held-out accuracy {acc}  z_w spread {r['z_w_restart_spread']:.3f}  to label-mean {r['distance_to_label_mean']:.3f}"
              + (f"  to oracle {r['distance_to_oracle']:.3f}" if "distance_to_oracle" in r else ""))
    print(f"-> {c.out / 'diagnose.json'}, {c.out / 'diagnose.png'}")
    return doc
