# Differential-drive robots (conncbf/core/dynamics.py), selected with `robots=unicycle`: the keys of
# robots/default.yaml with the dynamics and limits below (each can still be overridden).
#   dynamics   unicycle: state (x, y, theta), inputs (v, omega), filtered at the look-ahead point
#   lookahead  l = 0.05 m (the schema's default)
#   v_max      1.0 m/s: |v| <= v_max (a hard row of the QP)
#   omega_max  10 rad/s: |omega| <= omega_max (a hard row; l*omega_max = 0.5 m/s sideways at the point)
#   wheels     null (robots.wheels=gritsbot adds the GRITSbot's wheel-speed rows)
dynamics: unicycle
v_max: 1.0
omega_max: 10.0
