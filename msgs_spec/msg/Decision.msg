# The agent's answer to one Observation: move to a waypoint of its map, or stop and ground an object.
std_msgs/Header header       # stamp: when agent_node published it; frame_id copied from the Observation
string episode_id            # Observation.episode_id
uint32 step                  # the Observation.step this answers
string source                # fully-qualified name of the agent node (sim_node / map_bridge_node take only their decision_source's)
bool stop                    # true: stop here (waypoint_id is "")
string waypoint_id           # the chosen node: a neighbour or any unvisited node of the agent's map
string object_id             # the grounded object when stopping ("" = none)
string fallback_waypoint_id  # if the step budget ends after this move: the visited node to end at ("" = stay)
string fallback_object_id    # ... and the object to ground there ("" = none)
bool history_only            # decided without Q-features (Q-model down or late): GE + LE only
bool future_beside           # FE's outputs came with the Q-features (qmodel_node ran FE beside the Q-model); false: FE ran here
string[] slot_ids            # the global action slots: slot 0 = "" (stop), then every node of the agent's map
float32[] fused_scores       # per slot: fused logits (-inf where not allowed)
float32[] global_scores      # per slot: GE logits (gated), -inf where not allowed
float32[] local_scores       # per slot: LE logit of stop / of the current candidates, -inf elsewhere
float32[] future_scores      # per slot: FE logits (gated); empty without a future branch or when history_only
float32[3] fusion_weights    # softmax weights of (GE, LE, FE); FE's is 0 when history_only
builtin_interfaces/Time observation_stamp  # header.stamp of the Observation this answers (end-to-end latency)
float32 q_wait_ms            # idle wait for the Q-features after the history branch was done (0 if they came first)
float32 inference_ms         # agent model time: history branch (on the observation) + future branch and fusion
float32 latency_ms           # Observation receipt -> Decision publish in agent_node
