# Output (conncbf/pipeline/store.py, mcaplog.py). Defaults: OutputConf in conncbf/pipeline/config.py.
#   root         results root (default: results)
#   run_id       set by the CLI (timestamp + random suffix)
#   sweep_id     set by the CLI for sweeps
#   mcap         write run.mcap (default: true)
#   distances    write distances.parquet (default: true)
#   distances_max_rows  cap on distances.parquet rows, steps x N(N-1)/2 (default: 5000000): above
#                it every k-th step (and the last) is stored, k in the file's metadata
#                (conncbf.distances_every); 0: every step (the full table)
#   flush_every  MCAP chunk flush period [steps] (default: 50)
#   mcap_hz      run.mcap logs at most this many steps per simulated second, plus the last
#                (default: 20; 0: every step)
