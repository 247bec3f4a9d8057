# A controller's decision for one control step of one arm.
std_msgs/Header header
# Episode and state step this command answers (ActuatorState.episode / .step).
uint64 episode
uint32 step
# Bit i (least significant first) engages spring i on the output; 0 locks it.
uint32 action
# The same bits as a vector of length n (clutches[i] == bool(action >> i & 1)).
bool[] clutches
# Who decided: the policy name (greedy, pd, random, a checkpoint name, ...).
string policy

# Motor torque at the joint (N m), held over the step: the tracking task
# (sim_node task:=track); within +-motor.torque_limit of the actuator YAML.
# 0 (the default) is the motor off, and what the goal task requires.
float64 motor_torque
