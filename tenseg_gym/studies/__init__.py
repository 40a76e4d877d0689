"""Studies: the paper's Section VI (:mod:`.paper`) and the estimator benchmark
(:mod:`.bench`: config, run, report)."""
