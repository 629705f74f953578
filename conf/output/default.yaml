root: results       # results root
run_id: ???         # set by the CLI (timestamp + random suffix)
sweep_id: ???       # set by the CLI for sweeps
mcap: true          # write run.mcap
distances: true     # write distances.parquet
flush_every: 50     # MCAP chunk flush period [steps]
mcap_hz: 20.0       # /scene and /inputs in run.mcap at most this often per simulated second (0: every step); /metrics every step
