# How an episode ended, scored exactly like the REVERIE scorer (navq_core.eval.score_episode).
std_msgs/Header header       # stamp: when the episode ended
string episode_id            # Instruction.episode_id
uint32 step                  # decisions applied
string instr_id              # the dataset's instruction id
string scan                  # scene / map name
string[] trajectory          # every viewpoint walked through, start included
string pred_object_id        # the grounded object ("" = none)
string outcome               # "stopped" (agent chose stop), "budget" (step budget spent), "rejected" (an invalid
                             # decision, see reason), "timeout" (no decision in time), "aborted" (node shutdown)
string reason                # why, for "rejected" / "timeout" / "aborted"; "" otherwise
bool stopped                 # the agent chose stop
bool success                 # SR: final viewpoint is a goal viewpoint (false unless outcome is stopped / budget)
bool oracle_success          # OSR: some trajectory viewpoint is a goal viewpoint
bool rgs                     # remote grounding success: success and the right object
float64 spl                  # success weighted by path length, in [0, 1]
float64 rgspl                # RGS weighted by path length, in [0, 1]
float64 tl                   # trajectory length, metres
float64 ne                   # navigation error: shortest metres from the final viewpoint to the path end
float64 shortest             # L*: shortest metres from the start to the path end
float32[] round_trip_ms      # per decision applied: this node published the observation -> received its decision
                             # (ms, this node's monotonic clock; the loop through agent_node and qmodel_node)
