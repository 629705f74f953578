# @package _global_
# Fig. disgregative (b): N = 40 starting in C (lambda2(0) = 2.93 > eps).
defaults:
  - override /task: disgregative
  - override /controller: global
experiment: disgregative_40
robots: {n: 40, R: 4.5, layout: disgregative_40}  # 7-column grid, spacing 1: lambda2(0) = 2.93, peak 3.27
# (R = 2.5 gave a peak of 0.42 on the paper's axis to 4.5; R = 4.5 uses it and stays >= eps)
filter: {eps: 0.1, d_min: 0.5}
sim: {dt: 0.01, T: 20.0}
