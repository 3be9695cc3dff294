"""One positioner cell on a full ROS 2 Jazzy install: ``ros2 launch positioner_bringup cell.launch.py``.

The same nodes, parameters files and namespace as ``positioner cell`` starts without ``launch``.
Arguments: ``namespace`` (default ''), ``actuator`` (a Table 1 preset), ``real_time_factor``.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory('positioner_bringup')) / 'config'
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value=''),
        DeclareLaunchArgument('actuator', default_value='R1-400 Polna'),
        DeclareLaunchArgument('real_time_factor', default_value='1.0'),
        Node(package='positioner_sim', executable='actuator_sim', namespace=namespace,
             parameters=[str(config / 'actuator_sim.yaml'),
                         {'actuator': LaunchConfiguration('actuator'),
                          'real_time_factor': LaunchConfiguration('real_time_factor')}]),
        Node(package='positioner_controller', executable='positioner_controller', namespace=namespace,
             parameters=[str(config / 'positioner_controller.yaml')]),
        Node(package='positioner_autotune', executable='positioner_autotune', namespace=namespace,
             parameters=[str(config / 'positioner_autotune.yaml')]),
    ])
