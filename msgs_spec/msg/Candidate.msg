# A navigable neighbour of the agent's current viewpoint (navq_core.sim.env.Candidate).
# Angles and lengths are float64 so a message round trip gives the in-process values exactly.
string id                    # node id in the scene graph (unique within the scene)
geometry_msgs/Pose pose      # the neighbour's position in the map frame (metres, z up); orientation unused
float64 heading              # rad, absolute direction current -> neighbour: from +y, clockwise (toward +x), MP3D convention
float64 elevation            # rad, atan2(dz, horizontal distance)
uint8 view_index             # the panorama view (0-35, 12 * row + heading step) that looks toward the neighbour
float64 distance             # edge length, metres
