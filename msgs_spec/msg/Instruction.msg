# The instruction of an episode. Latched: reliable + transient_local, depth 1, so a node that
# starts late still receives the current episode's instruction.
std_msgs/Header header       # stamp: when the episode started; frame_id: the map frame
string episode_id            # unique per run of an episode ("<instr_id>#<run>.<sim session>"); every dynamic message of the episode carries it
uint32 step                  # always 0 (the instruction precedes the first decision)
string instr_id              # the dataset's instruction id (REVERIE "<id>_<k>"); several runs may share it
string scan                  # scene / map name
string text                  # the natural-language instruction
string feature_space         # observation space of the views and objects: "text:<encoder>" (e.g. "text:minilm-l6-v2") or "image:<encoder>"
uint32 max_steps             # the episode's decision budget
string source                # fully-qualified name of the node that started the episode (agent_node takes only its episode_source's)
