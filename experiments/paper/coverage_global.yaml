# @package _global_
# Fig. coverage, h(x): N = 4 Lloyd coverage of a 10 x 10 uniform domain from a corner.
defaults:
  - override /task: coverage
  - override /controller: global
experiment: coverage_global
robots: {n: 4, R: 4.0, layout: coverage_4}   # R = 4 < what full coverage needs: connectivity binds
filter: {eps: 0.1, d_min: 0.5}
sim: {dt: 0.01, T: 20.0}
