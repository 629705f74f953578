eps: 0.1              # connectivity threshold epsilon (paper: 0.1)
gain: 1.0             # class-K gain k of alpha(h)
alpha: linear         # linear: k h | cubic: k h^3
d_min: 0.5            # collision distance [m]; 0 disables collision CBFs
collision_gain: null  # gain of the collision CBFs (null: same as gain)
u_max: null           # per-robot speed limit ||u_i|| <= u_max [m/s] (null: none)
infeasible: relax     # relax | stop | raise
slack_penalty: 1.0e6  # rho of the relaxed connectivity rows
eig_band: 0.05        # also constrain every eigenvalue within this band of lambda2
eig_max: 4            # at most this many eigenvalue rows
tol: 1.0e-9           # Clarabel tolerances (active set: feasibility tolerance)
solver: clarabel      # clarabel | active_set (warm-started exact active-set QP, Clarabel fallback; no u_max)
