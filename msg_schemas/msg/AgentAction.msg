# The action a robot's agent chose, published on /<robot>/action.

std_msgs/Header header

string agent_id
uint64 episode_id
# The AgentObservation.step this action answers.
uint32 step

# Index into AgentTypeSpec.action_names.
int32 action
# True when the node substituted a safe action (no policy output in time, invalid action, or error).
bool fallback
