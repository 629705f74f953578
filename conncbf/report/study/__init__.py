"""The study report (:func:`.build.write_study`): ``conncbf report`` on any set of runs that is not
(only) the paper set, and ``conncbf study``.

* :mod:`.runs`    -- completed runs, their swept keys, per-run scalars and verdicts; changed paper
  experiments (:func:`.runs.is_paper_set`)
* :mod:`.tables`  -- groups, seed statistics, paired comparisons, rates (:mod:`conncbf.report.stats`)
* :mod:`.figures` -- λ2 / min distance / H over time and the strip plot (CSV + PGF + PNG)
* :mod:`.summary` -- summary.md
"""
