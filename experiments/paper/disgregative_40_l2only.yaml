# @package _global_
# Sec. VI-B (Fig. disgregative (b), N = 40) with the paper's QP as written: the lambda2 row only
# (Eq. 12). A finding, not a paper figure: the reproduce summary compares it with disgregative_40.
# eig_band = 0 keeps only lambda2's row on this branch; at the merge with the "sci" branch the lead
# switches this line to `filter.crossing: none` (same meaning: the lambda2 row only).
defaults:
  - /paper/disgregative_40
  - _self_
experiment: disgregative_40_l2only
filter: {eig_band: 0.0}
