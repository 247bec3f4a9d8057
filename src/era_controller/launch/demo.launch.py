"""The closed loop in a full ROS 2 install:

    ros2 launch era_controller demo.launch.py n:=5 policy:=greedy episodes:=20

sim_node (lockstep, the report's test starts) and policy_node as two
processes. When sim_node has run its episodes and exits, the launch shuts
down (policy_node with it), so the command ends. In the project's own
environment without ros2launch, use `closed_loop` (one process) or the two
executables by hand.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    args = {
        "n": ("5", int),
        "policy": ("greedy", str),
        "checkpoint": ("", str),
        "episodes": ("20", int),
        "seed": ("0", int),
        "mode": ("lockstep", str),
        "starts": ("report", str),
        "namespace": ("", str),
    }
    declared = [DeclareLaunchArgument(name, default_value=default) for name, (default, _) in args.items()]

    def value(name):
        return ParameterValue(LaunchConfiguration(name), value_type=args[name][1])

    ns = LaunchConfiguration("namespace")
    sim = Node(package="era_sim", executable="sim_node", name="sim_node", namespace=ns, output="screen",
               parameters=[{"n": value("n"), "episodes": value("episodes"), "seed": value("seed"),
                            "mode": value("mode"), "starts": value("starts")}])
    policy = Node(package="era_controller", executable="policy_node", name="policy_node", namespace=ns,
                  output="screen",
                  parameters=[{"n": value("n"), "policy": value("policy"), "checkpoint": value("checkpoint")}])
    # sim_node exits once its episodes have run: end the launch, policy_node too
    done = RegisterEventHandler(OnProcessExit(target_action=sim, on_exit=[
        EmitEvent(event=Shutdown(reason="sim_node ran its episodes"))]))
    return LaunchDescription(declared + [policy, sim, done])
