"""``backlash-mpc bench``: the solver benchmarks. Nothing in the core imports this package."""
