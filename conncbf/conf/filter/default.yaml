# Safety filter (conncbf/core/control/ + qp/ + cbf.py). The keys, types and defaults are those of
# conncbf.FilterParams (the schema is generated from it; `FilterParams()` is this group's default),
# so nothing is restated here. Override on the command line, e.g. `filter.eps=0.2`.
#   eps             connectivity threshold epsilon (paper: 0.1)
#   gain            class-K gain k of alpha(h)
#   alpha           linear: k h | cubic: k h^3
#   d_min           collision distance [m]; 0 disables collision CBFs
#   collision_gain  gain of the collision CBFs (null: same as gain)
#   u_max           per-robot speed limit ||u_i|| <= u_max [m/s] (null: none)
#   infeasible      relax | stop | raise
#   slack_penalty   rho of the relaxed connectivity rows
#   eig_band        also constrain every eigenvalue within this band of lambda2
#   band_mode       fixed: eig_band | step: every eigenvalue that can reach lambda2 within one step (2*dt*rate bound)
#   eig_max         at most this many eigenvalue rows
#   tol             Clarabel tolerances (active set: feasibility tolerance)
#   solver          auto (closed form for one row, exact dense dual QP for small QPs, Clarabel otherwise) | clarabel (closed form, else Clarabel) | active_set (every candidate pair in one warm-started exact active-set QP, Clarabel fallback; no u_max); the table: conncbf.core.qp.STRATEGIES
#   crossing        lmi: eigenspace condition V^T Ldot(u) V + alpha(Lambda_V - eps I) >= 0 (PSD) | rows | none
#   discrete        verify: check the Euler step x + dt*u, tighten and re-solve on failure | off
#   mode            centralized: one QP over the team's input | per_robot: each robot one QP over its own input with its share of every team row (lambda2 row 1/N, pair rows 1/2; docs/design.md)
