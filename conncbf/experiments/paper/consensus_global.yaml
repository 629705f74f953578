# @package _global_
# Fig. consensus, h(x) enabled: N = 9 weighted consensus from the searched start
# (conncbf/experiments/paper/search_consensus.py --seed 0; conncbf.core.layouts.CONSENSUS_9).
defaults:
  - override /task: consensus
  - override /controller: global
experiment: consensus_global
robots: {n: 9, R: 7.0, layout: consensus_9}   # R = 7: the search's R
task: {weighting: weighted, gain: 5.0}        # u = -5 L x: see search_consensus.py (binary never disconnects)
filter: {eps: 0.1, d_min: 1.5, collision_gain: 10.0}  # paper: eps 0.1, d_min 1.5; alpha of h_safety: not given
sim: {dt: 0.01, T: 20.0}                      # paper's horizon
