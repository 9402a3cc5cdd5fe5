"""Copy a finished behaviour run with only its snapshots up to one label, to commit it (a medium run:
medium and medium-replay read nothing after `medium`).

    python experiments/prune_behavior.py runs/medium/hopper-medium experiments/behavior_policies/hopper-medium
"""

import argparse
import json

from ple_jax.behavior import prune_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", help="a finished run (index.json status 'done')")
    p.add_argument("dst", help="new or empty directory")
    p.add_argument("--upto", default="medium", help="the last label kept (default medium)")
    a = p.parse_args()
    index = prune_run(a.src, a.dst, a.upto)
    print(json.dumps({"kept": len(index["snapshots"]), "dropped": len(index["pruned"]["dropped"]), "labels": index["labels"]}))


if __name__ == "__main__":
    main()
