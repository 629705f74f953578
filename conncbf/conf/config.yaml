# conncbf root config. Groups mirror the code: task (conncbf/core/tasks), controller
# (conncbf/core/control), robots (conncbf/core/layouts.py), sim (conncbf/core/sim.py),
# filter (conncbf/core/control + qp + cbf.py), world (conncbf/core/obstacles.py),
# estimator, comm (conncbf/core/estimation),
# output (conncbf/pipeline/store.py, mcaplog.py).
defaults:
  - schema
  - task: consensus
  - controller: global
  - robots: default
  - sim: default
  - world: open
  - filter: default
  - estimator: default
  - comm: default
  - output: default
  - _self_
  - optional paper: null   # conncbf/experiments/paper/*.yaml: the paper's figures
  - override hydra/launcher: joblib
  # no per-run hydra_app.log (the manifest records the run) and no Hydra INFO lines scrolling
  # above the sweep's progress bar; warnings and errors still reach stderr
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

# run name recorded in the manifest (experiment configs set it)
experiment: adhoc
seed: 0

hydra:
  searchpath:
    - pkg://conncbf.experiments
  run:
    dir: ${output.root}/${output.run_id}
  sweep:
    dir: ${output.root}/${output.sweep_id}
    subdir: ${hydra:job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: "/"
        exclude_keys: [output.root, output.sweep_id, output.run_id, hydra.launcher.n_jobs]
