"""Benchmarks of the conncbf safety filter against typical hand-written baselines."""
