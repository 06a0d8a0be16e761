"""Sweeps of `silo train` runs: Table 1 and the paper's ablations (`silo experiments`)."""
