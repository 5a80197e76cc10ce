# Health counters of one robot's agent node, published on /<robot>/diagnostics.

std_msgs/Header header

string agent_id
# Parallel arrays: counter_values[i] is the value of counter_names[i] (e.g. "actions_sent", "fallbacks").
string[] counter_names
uint64[] counter_values
# Empty when no error happened since start.
string last_error
