# @package _global_
# Sec. VI-B (Fig. disgregative (b), N = 40) with the paper's QP as written: the lambda2 row only
# (Eq. 12). A finding, not a paper figure: the reproduce summary compares it with disgregative_40.
# `filter.crossing: none` keeps only lambda2's row (no eigenspace condition) and `discrete: off`
# drops the sampled-data check: the paper's QP exactly as written.
defaults:
  - /paper/disgregative_40
  - _self_
experiment: disgregative_40_l2only
filter: {crossing: none, discrete: "off"}
