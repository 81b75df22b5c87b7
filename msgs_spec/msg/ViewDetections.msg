# The labelled detections of one camera view: the input of map_bridge_node's labels mode.
# A robot that turns in place (or has several cameras) publishes one message per view; the
# bridge bins views into the panorama's 12 headings x 3 elevations by view_heading/elevation.
std_msgs/Header header       # stamp: capture time (views older than the robot's arrival are ignored); frame_id: map frame
float64 view_heading         # rad, absolute direction of the camera's optical axis: from +y clockwise (MP3D)
float64 view_elevation       # rad, the camera's pitch (0 = level, positive = up)
LabelledDetection[] detections  # everything detected in this view (may be empty: an empty view is still a view)
