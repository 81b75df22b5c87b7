# The instruction of an episode (latched: reliable + transient_local, depth 1).
std_msgs/Header header
string episode_id      # unique per episode; every dynamic message of the episode carries it
string scan            # scene / map name
string text            # the natural-language instruction
