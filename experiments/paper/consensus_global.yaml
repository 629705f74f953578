# @package _global_
# Fig. consensus, h(x) enabled: N = 9 weighted consensus from the searched start.
defaults:
  - override /task: consensus
  - override /controller: global
experiment: consensus_global
robots: {n: 9, R: 7.0, layout: consensus_9}   # R = 7: the searched start (search_consensus.py)
filter: {eps: 0.1, d_min: 1.5}                # paper: eps = 0.1, d_min = 1.5
sim: {dt: 0.01, T: 20.0}                      # paper's horizon
