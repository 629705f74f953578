# @package _global_
# Study: does the global h(x) give a lower locational cost than h_local, and at what cost in
# lambda2 margin and compute? (Capelli & Sabattini 2020, Sec. VI: the paper answers it with one
# run per case; this asks it over seeds.)  Run and report it with one command:
#
#     conncbf study global_vs_local -j 2
#
# (or by hand: conncbf sweep +studies=global_vs_local task=... controller=... robots.n=... seed=...
# with the sweep axes below, then conncbf report <sweep>).
# Tasks: consensus from random connected starts; the disconnecting input (Eq. disgregative);
# coverage with a non-uniform density (a heavy bump far from the start box's centre).
# Starts: random layouts (seeded) inside C (lambda2(0) > eps: the forward-invariance claim is about
# starts in C), box side R*max(1, 0.6*sqrt(N)), all distances > d_min;
# d_min = 0.8 m makes the collision CBFs bind in the contracting runs (consensus, some coverage)
# and not in the spreading ones (disgregative).
experiment: global_vs_local
robots: {R: 4.0, layout: random, min_lambda2: "${filter.eps}"}   # starts inside C: lambda2(0) > eps
filter: {eps: 0.1, d_min: 0.8}
sim: {dt: 0.01, T: 6.0}       # 600 steps: coverage and consensus settle well within 6 s
task:
  density:
    base: 0.2
    bumps:
      - {mean: [8.0, 8.0], std: 1.5, weight: 5.0}
output: {mcap: false, distances: false}   # the study reads steps.parquet and robots.parquet only
hydra:
  sweeper:
    params:
      task: consensus,disgregative,coverage
      controller: global,local,none
      robots.n: 4,8,16
      seed: range(1,21)      # 20 seeds: 540 runs, about 10 min on 2 cores (docs/studies/global_vs_local.md)
