"""Every command's whole job as a library function of one typed config: it checks its inputs, does the work, writes
its output files and returns the document it wrote (the CLI only parses flags into the config and calls it).

    stages.pretrain_from_files(PretrainRunConfig(...))          # ple-jax pretrain
    stages.adapt_from_files(AdaptRunConfig(...))                # ple-jax adapt  -> a PLE file
    stages.sample_from_files(SampleRunConfig(...))              # ple-jax sample -> plans .npz
    evaluate.evaluate_checkpoint(EvaluateConfig(...)) -> doc    # ple-jax evaluate (results JSON)
    compare.compare(CompareConfig(...)) -> doc                  # ple-jax compare: every method on one task
    ablate.ablate(AblateConfig(...)) -> doc                     # ple-jax ablate: priors × seeds × N_adapt × u
    latent.latent(LatentConfig(...)) -> doc                     # ple-jax latent: f(τ_full), probes, use of z
    steer.steer(SteerPeopleConfig(...)) -> doc                  # ple-jax steer: how far z moves plans per person
    diagnose.diagnose_run(DiagnoseRunConfig(...)) -> doc        # ple-jax diagnose

The configs and their input checks live in configs.py (compare's, which needs every method's config, in
compare_config.py): cheap to import, no jax program and no MJX. Import an experiment's module for its function.
"""
