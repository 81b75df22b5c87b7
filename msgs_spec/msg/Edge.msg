# An edge of the map between two waypoints (node ids), e.g. one the robot failed to traverse.
string source_id             # where the robot came from
string target_id             # the waypoint it could not reach
