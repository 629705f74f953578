# @package _global_
# Study: a channel the team must pass in single file (Capelli & Sabattini 2020, Sec. I: the global
# h(x) lets the team "re-arrange their interconnections to accommodate ... a narrow passage").
# The passage study's wall gap, here 0.35 m (one body of d_min = 0.3 m fits, two abreast do not),
# continued by a channel of length world.depth. The team starts packed (a 1.2 m box, so every pair
# is within R = 2 m: the local filter's initial graph is complete) and goes through to a goal grid
# beyond the channel's exit (task=passage). Run and report it with one command:
#
#     conncbf study corridor -j 2
#
# Axes: depth 0 (a gap in a wall) to 3 m, the three filters, N = 4 and 8, 20 seeds: 480 runs.
# In single file the team spans at least (N − 1)·d_min: 0.9 m at N = 4, 2.1 m at N = 8 > R, so
# at N = 8 a channel longer than the team cannot be crossed with every initial edge within R.
# T = 40 s at dt = 0.05 s (801 steps): every global run of the pilot was through by then.
experiment: corridor
defaults:
  - override /world: passage
  - override /task: passage
robots: {R: 2.0, layout: random, box: 1.2, min_lambda2: "${filter.eps}"}
filter: {eps: 0.1, d_min: 0.3}
world: {gap: 0.35}
sim: {dt: 0.05, T: 40.0}
output: {mcap: false, distances: false}   # the study reads steps.parquet and robots.parquet only
hydra:
  sweeper:
    params:
      world.depth: 0,1,2,3
      controller: global,local,none
      robots.n: 4,8
      seed: range(1,21)
