# The state of one ERA arm after a control step (or at the start of an episode).
uint8 RUNNING=0
uint8 GOAL_REACHED=1
uint8 ANGLE_OUT_OF_RANGE=2
uint8 SPRING_OUT_OF_RANGE=3
uint8 TIMEOUT=4
uint8 ABORTED=5

std_msgs/Header header
uint64 episode
# Control steps taken so far in this episode (0 at the start state).
uint32 step
# Joint angle (rad), velocity (rad/s), goal angle (rad).
float64 angle
float64 velocity
float64 goal
# Net joint torque (N m): spring torque minus gravity, at this state.
float64 torque
# Per spring i (length n): displacement x_i (m) and force u_i (k_i x_i + b_i) (N).
float64[] spring_displacement
float64[] spring_force
# Clutch bits applied in the last step (all false at the start of a test episode).
bool[] clutches
# Reward of the step that led here (0 at the start state).
float64 reward
# One of the constants above; RUNNING until the episode ends.
uint8 outcome

# The tracking task (sim_node task:=track): the reference angle now (rad;
# the goal task repeats its goal) and the motor torque of the last step (N m).
float64 reference
float64 motor_torque
# Energy of the episode so far (J; era_sim.plant): drawn from the supply
# (motor and clutches), dissipated (every mechanism), and the balance's
# residual (the integrator's error). The goal task's lossless model: 0.
float64 electrical_energy
float64 dissipated_energy
float64 energy_residual
# The tracking task: the reference at the next H control steps (rad; H =
# tracking.lookahead), what a tracking controller observes. Empty for the goal task.
float64[] reference_ahead
