# One object a detector found in a camera view (what map_bridge_node's labels mode reads).
# Bridge vision_msgs/Detection2D to it: id <- tracking id (or results[0].hypothesis.class_id
# plus a counter), label <- the class name of results[0].hypothesis.class_id, score <-
# results[0].hypothesis.score, heading / elevation <- the box centre through the camera model,
# distance <- a depth image or the detector's 3D estimate (0 if none), size <- box area / image area.
string id                    # object / track id, unique within the map; the Decision names it when stopping
string label                 # class name, e.g. "sink" (what the text agent was trained on)
string[] attributes          # optional adjectives, e.g. ["white", "ceramic"] -> "a white ceramic sink"
float32 score                # detector confidence in [0, 1]; below map_bridge_node's min_score it is ignored
float64 heading              # rad, absolute direction from the robot to the object: from +y clockwise (MP3D)
float64 elevation            # rad, atan2(dz, horizontal distance)
float64 distance             # metres from the camera (0 = unknown); a view names its objects nearest first
float64 size                 # normalised 2D box area in the view, in [0, 1] (0 when unknown)
