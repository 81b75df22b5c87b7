# One predicted Q-feature per candidate of an observation (episode, step).
std_msgs/Header header
string episode_id
uint32 step
string[] candidate_ids       # the candidates, in the order of the rows below
uint32 dim                   # feature dimension D
float32[] data               # len(candidate_ids) x dim, row-major
