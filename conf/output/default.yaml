root: results       # results root
run_id: ???         # set by the CLI (timestamp + random suffix)
sweep_id: ???       # set by the CLI for sweeps
mcap: true          # write run.mcap
distances: true     # write distances.parquet
flush_every: 50     # MCAP chunk flush period [steps]
mcap_hz: 20.0       # run.mcap logs at most this many steps per simulated second, plus the last (0: every step)
