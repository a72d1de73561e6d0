"""What users run: the strategy registry, scenario files, runs and their atomic output,
studies, sweeps and the paper's experiments."""
