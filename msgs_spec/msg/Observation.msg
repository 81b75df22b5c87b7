# What the agent observes at one decision step: exactly navq_core.agent.inputs.StepInput.
std_msgs/Header header       # stamp: when sim_node published it (the latency clock starts here); frame_id: map frame
string episode_id            # the episode (Instruction.episode_id)
uint32 step                  # decision index within the episode: 0 at the start, +1 per decision
string node_id               # the agent's current viewpoint
geometry_msgs/Pose pose      # its position (map frame, metres); orientation: the agent's heading as a yaw quaternion
float64 heading              # rad, the agent's heading (along the last edge walked), from +y clockwise (MP3D)
uint32 num_views             # 36: 3 elevation rows (-30, 0, +30 deg) x 12 headings, view k = 12 * row + heading step
uint32 dim                   # feature dimension D of the views and objects
float32[] data               # num_views x dim view features, row-major (view k = data[k*dim:(k+1)*dim])
uint32 q_dim                 # image views (an image agent): the size Dq of q_data; 0: the views are already the Q-model's text space
float32[] q_data             # num_views x q_dim text features of the same views (the Q-model's input, R(N), instruction match); empty when q_dim is 0
Candidate[] candidates       # the navigable neighbours, in the simulator's order
ObservedObject[] objects     # objects visible from here (the agent grounds one of them when it stops)
Edge[] blocked               # edges the robot failed to traverse in this episode (map_bridge_node): the agent drops them
