# @package _global_
# Fig. coverage, h_local: N = 4 Lloyd coverage of a 10 x 10 uniform domain from a corner.
defaults:
  - override /task: coverage
  - override /controller: local
experiment: coverage_local
robots: {n: 4, R: 4.0, layout: coverage_4}   # R = 4 < what full coverage needs: connectivity binds
filter: {eps: 0.1, d_min: 0.5}
sim: {dt: 0.01, T: 20.0}
