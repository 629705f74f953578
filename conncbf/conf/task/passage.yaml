# Through a gap to goals beyond a wall (conncbf/core/tasks/passage.py); use with world=passage.
# Defaults: TaskConf in conncbf/pipeline/config.py (from conncbf.core.tasks.Passage).
#   gain      k of u = k (target - x), saturated at v_max (default: 1.0)
#   v_max     speed cap of the desired input [m/s] (default: 1.0)
#   goal      centre of the goal grid (null: 2.5 m beyond the wall, at the gap)
#   via       the aim point before the wall (null: 1 m beyond the gap's centre)
#   spacing   goal grid spacing [m] (default: 0.6)
name: passage
