# h(x) = lambda2 - eps (eq. cbf) + collision CBFs (eq. cbf_collision)
name: global
