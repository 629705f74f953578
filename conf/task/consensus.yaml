# Consensus (Sec. VI-A): u_i = k sum_j w_ij (x_j - x_i)
name: consensus
gain: 1.0
weighting: weighted  # weighted: w_ij = a_ij of eq. (weight) (u = -Lx); binary: w_ij = 1 in range
