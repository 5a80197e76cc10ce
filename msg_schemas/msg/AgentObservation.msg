# What one robot sees at one decision step, published by the simulator (or the robot's perception)
# on /<robot>/observation. The agent answers with an AgentAction carrying the same episode_id and step.

std_msgs/Header header

# Agent name from the TeamSpec, e.g. "stalker_0"; also the robot's namespace.
string agent_id
# Agent type from the TeamSpec, e.g. "stalker"; selects the type policy.
string agent_type

uint64 episode_id
uint32 step

# float32 vector of length AgentTypeSpec.obs_size.
float32[] observation
# One entry per action (AgentTypeSpec.n_actions); true = the action is allowed now.
bool[] action_mask

# Team reward of the transition that led to this observation.
float32 reward
bool terminated
bool truncated
