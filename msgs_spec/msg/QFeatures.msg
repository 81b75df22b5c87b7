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
# FE beside the Q-model (qmodel_node's future_beside): the agent's future encoder run here, right
# after the Q-model, over the agent's map; agent_node then only fuses. All empty / 0 when
# qmodel_node did not run it (then agent_node runs FE on the Q-features above).
string fe_model              # fingerprint of the model FE ran with (navq_core.agent.future_beside.future_fingerprint);
                             # agent_node uses the outputs only when it is its own model's
string[] map_node_ids        # the map FE ran over: node id per global slot (slot 0 = "" for stop), as Decision.slot_ids
uint32 fe_dim                # hidden size H of the FE outputs
float32[] fe_data            # len(map_node_ids) x fe_dim FE outputs, row-major
float32 fe_ms                # FE time for this step (after the Q-model's inference_ms)
