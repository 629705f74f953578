# A straight wall across the team's way with one gap (the narrow passage of the paper's Sec. I).
#   gap        free width between the two wall ends [m]
#   wall_x     the wall is the line x = wall_x (null: 1 m beyond the rightmost robot at the start)
#   gap_y      the gap's centre (null: the team's mean y at the start)
#   thickness  wall thickness [m]; length: each wall piece's length [m]
#   depth      a channel of width `gap` and this length beyond the wall [m] (0: a gap in a wall);
#              the targets and the crossing line are beyond the channel's exit
# With task=passage the robots go to the gap's mouth, then to goals beyond the wall.
name: passage
