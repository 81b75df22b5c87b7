# A navigable neighbour of the agent's current viewpoint.
string id                    # node id in the scene graph
geometry_msgs/Pose pose      # position of the neighbour in the map frame
float32 heading              # rad, from +y clockwise (toward +x), as MP3D
float32 elevation            # rad
uint8 view_index             # panorama view (0-35) that looks toward the neighbour
float32 distance             # edge length, metres
