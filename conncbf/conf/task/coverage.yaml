# Lloyd coverage (Sec. VI-C): u_i = -k (x_i - c_i) over a rectangle with density phi.
# Defaults: TaskConf in conncbf/pipeline/config.py (from conncbf.core.tasks.Coverage).
#   gain        k (default: 1.0)
#   domain      [xmin, xmax, ymin, ymax] [m] (default: [0, 10, 0, 10])
#   resolution  raster cells along the longer side (midpoint rule, O(h^2) error) (default: 100)
#   density     base: uniform part of phi (default: 1.0);
#               bumps: list of {mean: [x, y], std: s, weight: w} Gaussian bumps (default: [])
name: coverage
