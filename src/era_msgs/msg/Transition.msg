# One environment step, for learners: (s, a, r, s', terminated, truncated).
# Observation layout (the report's): [clutches(n), spring_displacement(n), angle, velocity, goal].
std_msgs/Header header
uint64 episode
# Step index of `observation` in its episode (the state step the action answered).
uint32 step
float64[] observation
uint32 action
float64 reward
float64[] next_observation
bool terminated
bool truncated
