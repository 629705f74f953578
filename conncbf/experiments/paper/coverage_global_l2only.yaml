# @package _global_
# Sec. VI-C (Fig. coverage, h(x)) with the paper's QP as written: the lambda2 row only (Eq. 12),
# no rows for the eigenvalues next to lambda2. A finding, not a paper figure: the reproduce summary
# compares it with coverage_global (min lambda2, time below eps, input sign reversals).
# Measured: on the 10 x 5 domain lambda2 and lambda3 separate right after t = 0 (a 2:1 rectangle),
# so both QPs give the same run (min lambda2 0.1, 0 sign reversals). The crossing case is N = 40
# (732 reversals, min lambda2 0.046); the old square coverage (10 x 10, R = 4) fell to 0.0053.
# `filter.crossing: none` keeps only lambda2's row (no eigenspace condition) and `discrete: off`
# drops the sampled-data check: the paper's QP exactly as written.
defaults:
  - /paper/coverage_global
  - _self_
experiment: coverage_global_l2only
filter: {crossing: none, discrete: "off"}
