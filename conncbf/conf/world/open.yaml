# Static obstacles (conncbf/core/obstacles.py). Defaults: WorldConf in conncbf/pipeline/config.py.
# open: no obstacles besides the discs/walls listed here.
#   discs         [[x, y, radius], ...] [m]
#   walls         [[x1, y1, x2, y2, thickness], ...] [m] (capsules: rounded ends)
#   robot_radius  body radius the obstacles keep clear of [m] (null: filter.d_min / 2)
name: open
