# Lloyd coverage (Sec. VI-C): u_i = -k (x_i - c_i) over a rectangle with density phi
name: coverage
gain: 1.0
domain: [0.0, 10.0, 0.0, 10.0]   # xmin, xmax, ymin, ymax [m]
resolution: 100                  # raster cells along the longer side (midpoint rule, O(h^2) error)
density:
  base: 1.0                      # uniform part of phi
  bumps: []                      # list of {mean: [x, y], std: s, weight: w} Gaussian bumps
