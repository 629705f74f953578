# The team and its start (conncbf/core/layouts.py). Defaults: RobotsConf in conncbf/pipeline/config.py.
#   n          number of robots (default: 4)
#   dim        2 or 3 (default: 2)
#   R          communication range [m] (default: 4.0)
#   dynamics   single_integrator: eq. (sinint), the paper's | unicycle: differential drive (x, y, theta),
#              filtered at the look-ahead point (conncbf/core/dynamics.py) (default: single_integrator)
#   lookahead  unicycle: look-ahead distance l [m]; collision distance on the points d_min + 2l (default: 0.05)
#   v_max      unicycle: |v| <= v_max [m/s], hard (null: no limit)
#   omega_max  unicycle: |omega| <= omega_max [rad/s], hard (null: no limit)
#   wheels     unicycle: wheel-speed limits of a preset, gritsbot (r 0.016 m, axle 0.105 m, 12.5 rad/s) (null: none)
#   heading    unicycle: every start heading [rad] (null: seeded uniform in [-pi, pi)); the layout places the points
#   hold       unicycle: which lambda2 the filter holds >= eps: points (the look-ahead points') | centres (the points'
#              lambda2 >= eps + centre_lambda2_gap, so the centres' >= eps; controller=global, no estimator) (default: points)
#   layout     random | grid | circle | explicit | a named paper layout (default: random)
#   spacing    grid spacing [m] (default: 1.0)
#   radius     circle radius [m] (default: 2.0)
#   box        random: side of the box [m] (null: from N and R)
#   min_lambda2  random: redraw until λ2(0) > this (default: ${filter.eps}, a start inside C; e.g. 1e-6: any connected start)
#   jitter     grid: uniform jitter [m], seeded by `seed` (default: 0)
#   positions  explicit: list of N points
