# Consensus (Sec. VI-A): u_i = k sum_j w_ij (x_j - x_i). Defaults: TaskConf in conncbf/pipeline/config.py.
#   gain       k (default: 1.0)
#   weighting  weighted: w_ij = a_ij of eq. (weight) (u = -Lx) (default) | binary: w_ij = 1 in range
name: consensus
