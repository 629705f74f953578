# Disconnecting input, eq. (disgregative): u_i = k [cos(2 pi i/(N+1)), sin(2 pi i/(N+1))]
#   gain  k (default: 1.0)
name: disgregative
