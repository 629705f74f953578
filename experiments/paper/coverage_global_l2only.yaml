# @package _global_
# Sec. VI-C (Fig. coverage, h(x)) with the paper's QP as written: the lambda2 row only (Eq. 12),
# no rows for the eigenvalues next to lambda2. A finding, not a paper figure: the reproduce summary
# compares it with coverage_global (min lambda2, time below eps, input sign reversals).
# Measured: on the 10 x 5 domain lambda2 and lambda3 separate right after t = 0 (a 2:1 rectangle),
# so both QPs give the same run (min lambda2 0.1, 0 sign reversals). The crossing case is N = 40
# (732 reversals, min lambda2 0.046); the old square coverage (10 x 10, R = 4) fell to 0.0053.
# eig_band = 0 keeps only lambda2's row on this branch; at the merge with the "sci" branch the lead
# switches this line to `filter.crossing: none` (same meaning: the lambda2 row only).
defaults:
  - /paper/coverage_global
  - _self_
experiment: coverage_global_l2only
filter: {eig_band: 0.0}
