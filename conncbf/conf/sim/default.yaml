# Simulation (conncbf/core/sim.py). Defaults: those of conncbf.simulate (SimConf in
# conncbf/pipeline/config.py reads them from its signature).
#   dt  forward-Euler step [s] (default: 0.01)
#   T   horizon [s], as in the paper's figures (default: 20.0)
