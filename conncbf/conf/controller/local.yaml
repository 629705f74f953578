# h_local = R^2 - d_ij^2 on every initial edge + collision CBFs
name: local
