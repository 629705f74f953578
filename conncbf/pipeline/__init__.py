"""The pipeline layer: configs (Hydra structured schema), the runner, manifests, Parquet tables,
the MCAP log, the run catalog and the sweep entry point. Everything here does I/O; the maths it
runs comes from :mod:`conncbf.core`."""
