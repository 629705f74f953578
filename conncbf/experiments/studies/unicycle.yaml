# @package _global_
# Study: single integrators (the paper, eq. sinint) against differential-drive unicycles under the
# same filter (conncbf/core/dynamics.py; docs/design.md, "Unicycles"). Run and report it with:
#
#     conncbf study unicycle -j 2
#
# Axes: robots = default (single integrator) | unicycle (conf/robots/unicycle.yaml: |v| <= 1 m/s,
# |omega| <= 10 rad/s, look-ahead l = 0.05 m), the three tasks, N = 4, 8, 16, 20 seeds, the global
# filter: 360 runs. The settings of the global_vs_local study (starts random inside C, d_min = 0.8 m
# between bodies, T = 6 s at dt = 0.01 s). A unicycle's layout places its look-ahead points with
# spacing d_min + 2l (the single integrator's draw of the same seed when that keeps the spacing,
# else a redraw), its centres l behind them at seeded headings. Read per run: the task metric, min lambda2 (the points': held by the filter)
# and min lambda2_centres (the robots': recorded), limit_violations, min distance of the bodies,
# and the QP's solve time per step.
experiment: unicycle
robots: {R: 4.0, layout: random, min_lambda2: "${filter.eps}"}   # starts inside C: lambda2(0) > eps
filter: {eps: 0.1, d_min: 0.8}
sim: {dt: 0.01, T: 6.0}
task:
  density:
    base: 0.2
    bumps:
      - {mean: [8.0, 8.0], std: 1.5, weight: 5.0}
controller: {name: global}
output: {mcap: false, distances: false}   # the study reads steps.parquet and robots.parquet only
hydra:
  sweeper:
    params:
      robots: default,unicycle
      task: consensus,disgregative,coverage
      robots.n: 4,8,16
      seed: range(1,21)      # 20 seeds: 360 runs
