n: 4
dim: 2
R: 4.0                        # communication range [m]
dynamics: single_integrator   # eq. (sinint); the only dynamics of the paper
layout: random                # random | grid | circle | explicit | a named paper layout
spacing: 1.0                  # grid spacing [m]
radius: 2.0                   # circle radius [m]
box: null                     # random: side of the box [m] (null: from N and R)
jitter: 0.0                   # grid: uniform jitter [m], seeded by `seed`
positions: null               # explicit: list of N points
