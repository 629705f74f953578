# @package _global_
# Study: the paper's future work (Capelli & Sabattini 2020, Sec. VII: "we are going to implement
# the proposed method in a decentralized fashion"): lambda2 estimated by the robots inside the
# filter (estimator.kind), the robots' own QPs (filter.mode=per_robot) and lost messages
# (comm.loss). Run and report it with one command:
#
#     conncbf study decentralized -j 2
#
# Axes: the three estimators x the two modes x three loss rates, on the disconnecting input and
# coverage, N = 4 and 10, 20 seeds: 1440 runs. (exact reads no message: its three loss rates are
# the same runs, kept so every cell has the same axes; one config hash, so the sweep runs each
# once and copies it: 1120 runs execute.) Starts random inside C, the settings of
# global_vs_local (R = 4 m, d_min = 0.8 m), at dt = 0.02 s for T = 4 s (200 steps).
experiment: decentralized
robots: {R: 4.0, layout: random, min_lambda2: "${filter.eps}"}
filter: {eps: 0.1, d_min: 0.8}
estimator: {rounds: 20, margin: 0.02}
sim: {dt: 0.02, T: 4.0}
task:
  density:
    base: 0.2
    bumps:
      - {mean: [8.0, 8.0], std: 1.5, weight: 5.0}
output: {mcap: false, distances: false}   # the study reads steps.parquet and robots.parquet only
hydra:
  sweeper:
    params:
      task: disgregative,coverage
      estimator.kind: exact,power,yang
      filter.mode: centralized,per_robot
      comm.loss: 0,0.05,0.2
      robots.n: 4,10
      seed: range(1,21)
