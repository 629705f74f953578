# @package _global_
# Study: the narrow passage (Capelli & Sabattini 2020, Sec. I: the global h(x) lets the team
# "re-arrange their interconnections to accommodate ... a narrow passage"; the paper never shows it).
# A wall 1 m beyond the start with one gap; the team aims through the gap and goes to a goal grid
# 2.5 m beyond (task=passage). Run and report it with one command:
#
#     conncbf study passage -j 2
#
# Axes: the gap's free width from just above one body diameter (0.3 m: d_min = 0.3 m, bodies of
# radius d_min/2) to several, the three filters, N = 4 and 8, 20 seeds: 720 runs.
# R = 2 m so that single file through the gap stretches the graph towards eps; starts random in C.
# T = 25 s at dt = 0.05 s (501 steps): every run of the pilot got its team through by 25 s.
experiment: passage
defaults:
  - override /world: passage
  - override /task: passage
robots: {R: 2.0, layout: random, min_lambda2: "${filter.eps}"}
filter: {eps: 0.1, d_min: 0.3}
sim: {dt: 0.05, T: 25.0}
output: {mcap: false, distances: false}   # the study reads steps.parquet and robots.parquet only
hydra:
  sweeper:
    params:
      world.gap: 0.35,0.45,0.6,0.8,1.2,2.0
      controller: global,local,none
      robots.n: 4,8
      seed: range(1,21)
