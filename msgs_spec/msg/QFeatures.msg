# One predicted Q-feature per candidate of an observation (episode, step), from qmodel_node.
std_msgs/Header header       # stamp: when the Q-features were published; frame_id copied from the Observation
string episode_id            # Observation.episode_id
uint32 step                  # Observation.step
string[] candidate_ids       # the observation's candidates, in the order of the rows below
uint32 dim                   # Q-feature dimension Dq
float32[] data               # len(candidate_ids) x dim, row-major
uint32 history_nodes         # trajectory nodes the Q-model has seen in this episode (fewer than the
                             # episode's when qmodel_node joined it late, e.g. after a restart)
float32 inference_ms         # Q-model time for this step
