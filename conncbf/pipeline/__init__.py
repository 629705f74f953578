"""The pipeline layer: the config (:mod:`~conncbf.pipeline.config`: the Hydra structured schema,
composition and hash; :mod:`~conncbf.pipeline.build`: config -> library objects;
:mod:`~conncbf.pipeline.preflight`: size and time estimates), the runner, the per-run metrics, manifests, Parquet tables, the MCAP log, the
run catalog and the sweep entry point. The maths it runs comes from
:mod:`conncbf.core`."""
