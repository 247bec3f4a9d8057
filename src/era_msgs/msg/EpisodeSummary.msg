# Published once when an episode ends. outcome uses the ActuatorState constants.
std_msgs/Header header
uint64 episode
uint32 steps
float64 episode_return
uint8 outcome
# The policy that produced the last command of the episode.
string policy
float64 goal
float64 start_angle
float64 start_velocity
