dt: 0.01   # forward-Euler step [s]
T: 20.0    # horizon [s], as in the paper's figures
