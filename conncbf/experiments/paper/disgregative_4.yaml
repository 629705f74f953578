# @package _global_
# Fig. disgregative (a): N = 4, 0 < lambda2(0) < eps; the CBF (also a CLF) brings lambda2 up to eps.
defaults:
  - override /task: disgregative
  - override /controller: global
experiment: disgregative_4
robots: {n: 4, R: 4.0, layout: disgregative_4}   # circle r = 2.7: lambda2(0) = 0.058
filter: {eps: 0.1, d_min: 1.0}
sim: {dt: 0.01, T: 20.0}
