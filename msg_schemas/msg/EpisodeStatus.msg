# Progress and outcome of one episode, published by the simulator on /episode.

std_msgs/Header header

string scenario
uint64 episode_id
# Steps taken so far (the final length once done is true).
uint32 length
bool won
# Sum of the team reward over the episode so far.
float32 episode_return
# Agent-steps for which no action arrived in time and a fallback was applied.
uint32 missing_actions
bool done
