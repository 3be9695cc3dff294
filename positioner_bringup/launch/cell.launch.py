"""One positioner cell on a full ROS 2 Jazzy install: ``ros2 launch positioner_bringup cell.launch.py``.

The same nodes, parameters files and namespace as ``positioner cell`` starts without ``launch``
(``ros2 launch positioner_bringup cell.launch.py --show-args`` lists the arguments). Every value a
user types is given its parameter's type here (``real_time_factor:=2`` is the double 2.0), because a
node refuses a parameter of another type than it declared.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, NotEqualsSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory('positioner_bringup')) / 'config'
    namespace = LaunchConfiguration('namespace')
    use_sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    record = LaunchConfiguration('record')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='', description='namespace of the cell, e.g. valve_01'),
        DeclareLaunchArgument('actuator', default_value='R1-400 Polna', description=(
            "Table 1 preset of the simulated actuator (`positioner presets` lists them); '' takes the "
            'geometry (stroke_mm, area_cm2, ...) from sim_params_file')),
        DeclareLaunchArgument('real_time_factor', default_value='1.0',
                              description='simulated seconds per wall second, 0.01..20'),
        DeclareLaunchArgument('use_sim_time', default_value='false', description=(
            'true: the simulator publishes /clock and the other nodes run on it (use_sim_time)')),
        DeclareLaunchArgument('record', default_value='', description=(
            "rosbag2 directory to record the cell's topics into (MCAP) with bag_recorder; '' = no recording")),
        DeclareLaunchArgument('sim_params_file', default_value=str(config / 'actuator_sim.yaml'),
                              description='params YAML of actuator_sim'),
        DeclareLaunchArgument('controller_params_file', default_value=str(config / 'positioner_controller.yaml'),
                              description='params YAML of positioner_controller (e.g. the autotune save_to file)'),
        DeclareLaunchArgument('autotune_params_file', default_value=str(config / 'positioner_autotune.yaml'),
                              description='params YAML of positioner_autotune'),
        Node(package='positioner_sim', executable='actuator_sim', namespace=namespace,
             parameters=[LaunchConfiguration('sim_params_file'),
                         {'actuator': ParameterValue(LaunchConfiguration('actuator'), value_type=str),
                          'real_time_factor': ParameterValue(LaunchConfiguration('real_time_factor'), value_type=float),
                          'publish_clock': use_sim_time}]),
        Node(package='positioner_controller', executable='positioner_controller', namespace=namespace,
             parameters=[LaunchConfiguration('controller_params_file'), {'use_sim_time': use_sim_time}]),
        Node(package='positioner_autotune', executable='positioner_autotune', namespace=namespace,
             parameters=[LaunchConfiguration('autotune_params_file'), {'use_sim_time': use_sim_time}]),
        Node(package='positioner_bringup', executable='bag_recorder', namespace=namespace,
             condition=IfCondition(NotEqualsSubstitution(record, '')),
             parameters=[{'output': ParameterValue(record, value_type=str), 'use_sim_time': use_sim_time}]),
    ])
