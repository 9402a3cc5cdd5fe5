"""The library's experiments, each a function of one typed config that writes its run folder and returns its
document (the CLI only parses flags for them):

    compare(CompareConfig(...)) -> compare.json's document   # every method on one task and N_query (compare.py)
    ablate(AblateConfig(...)) -> ablate.json's document      # PLE's priors × seeds × N_adapt × u (ablate.py)

The configs and their input checks live in configs.py (cheap to import: no jax program, no MJX); import the
experiment modules themselves for the functions (`from ple_jax.experiments.compare import compare`).
"""
