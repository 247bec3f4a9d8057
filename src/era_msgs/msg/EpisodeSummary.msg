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

# The tracking task (sim_node task:=track), for the whole episode (J unless
# noted; era_sim.plant.ENERGY_KEYS). The goal task's lossless model: 0, and
# rms_tracking_error is 0.
float64 rms_tracking_error     # rad
float64 electrical_energy      # motor + clutches, drawn from the supply
float64 motor_energy
float64 clutch_energy
float64 load_work              # work of the external load on the arm
float64 stored_change          # stored energy (elastic + kinetic + gravitational) at the end minus at the start
float64 energy_residual        # stored change - (motor work + load work - mechanical losses)
float64 dissipated_hysteresis
float64 dissipated_viscous
float64 dissipated_coulomb
float64 dissipated_copper
float64 dissipated_braking
float64 dissipated_clutch
