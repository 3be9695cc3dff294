"""One positioner cell on a full ROS 2 Jazzy install: ``ros2 launch positioner_bringup
cell.launch.py``.

The same nodes, parameters files and namespace as ``positioner cell`` starts without ``launch``
(``ros2 launch positioner_bringup cell.launch.py --show-args`` lists the arguments): a process per
node, or with ``one_process:=true`` the three nodes in one ``plant_host`` process, as ``positioner
cell`` runs them by default. Every value a user types is given its parameter's type here
(``real_time_factor:=2`` is the double 2.0), because a node refuses a parameter of another type
than it declared; both layouts take the same typed values.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, NotEqualsSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from positioner_bringup.foxglove_bridge import DEFAULT_HOST, DEFAULT_PORT
from positioner_runtime.names import CLOCK_TOPIC

#: The launch argument that names each node kind's params file.
PARAMS_FILE_ARGUMENTS = {
    'actuator_sim': 'sim_params_file',
    'positioner_controller': 'controller_params_file',
    'positioner_autotune': 'autotune_params_file',
}


def one_process_cell(
    context: LaunchContext,
    actuator: ParameterValue,
    real_time_factor: ParameterValue,
    use_sim_time: ParameterValue,
    write_protect: ParameterValue,
) -> list[Node]:
    """The plant_host of this one cell, its command line from the cell runner's own plant_nodes."""
    from positioner_bringup.cell import plant_nodes

    namespace = LaunchConfiguration('namespace').perform(context)
    (host,) = plant_nodes(
        {namespace: {'actuator': actuator.evaluate(context)}},
        hosts=1,
        real_time_factor=real_time_factor.evaluate(context),
        use_sim_time=use_sim_time.evaluate(context),
        write_protect=write_protect.evaluate(context),
        params_files={
            kind: LaunchConfiguration(argument).perform(context)
            for kind, argument in PARAMS_FILE_ARGUMENTS.items()
        },
    )
    return [Node(package=host.package, executable=host.executable, arguments=list(host.arguments))]


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory('positioner_bringup')) / 'config'
    namespace = LaunchConfiguration('namespace')
    actuator = ParameterValue(LaunchConfiguration('actuator'), value_type=str)
    real_time_factor = ParameterValue(LaunchConfiguration('real_time_factor'), value_type=float)
    use_sim_time = ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool)
    write_protect = ParameterValue(LaunchConfiguration('write_protect'), value_type=bool)
    record = LaunchConfiguration('record')
    per_node = UnlessCondition(LaunchConfiguration('one_process'))
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'namespace', default_value='', description='namespace of the cell, e.g. valve_01'
            ),
            DeclareLaunchArgument(
                'actuator',
                default_value='R1-400 Polna',
                description=(
                    "Table 1 preset of the simulated actuator (`positioner presets` lists them); "
                    "'' takes the "
                    'geometry (stroke_mm, area_cm2, ...) from sim_params_file'
                ),
            ),
            DeclareLaunchArgument(
                'real_time_factor',
                default_value='1.0',
                description='simulated seconds per wall second, 0.01..20',
            ),
            DeclareLaunchArgument(
                'use_sim_time',
                default_value='false',
                description=(
                    'true: the simulator publishes the cell\'s clock (<namespace>/clock) and the '
                    'other nodes run on it (use_sim_time)'
                ),
            ),
            DeclareLaunchArgument(
                'write_protect',
                default_value='false',
                description=(
                    'true: every node starts write protected (read-only write_protect): each '
                    'parameter write, autotune and signature request and drive service is '
                    'refused; the set point stays operable'
                ),
            ),
            DeclareLaunchArgument(
                'record',
                default_value='',
                description=(
                    "rosbag2 directory to record the cell's topics into (MCAP) with "
                    "bag_recorder; '' = no recording"
                ),
            ),
            DeclareLaunchArgument(
                'foxglove',
                default_value='false',
                description=(
                    f'true: also serve the cell to the Foxglove app on ws://{DEFAULT_HOST}:'
                    '<foxglove_port>, read only (foxglove_bridge, as `positioner cell --foxglove`)'
                ),
            ),
            DeclareLaunchArgument(
                'foxglove_port',
                default_value=str(DEFAULT_PORT),
                description='TCP port of the Foxglove server with foxglove:=true, 0..65535',
            ),
            DeclareLaunchArgument(
                'one_process',
                default_value='false',
                description=(
                    'true: simulator, controller and autotune in one plant_host process (as '
                    '`positioner cell` runs '
                    'them: less CPU, the 400 Hz state and drive never leave the process); false: '
                    'a process per node'
                ),
            ),
            DeclareLaunchArgument(
                PARAMS_FILE_ARGUMENTS['actuator_sim'],
                default_value=str(config / 'actuator_sim.yaml'),
                description='params YAML of actuator_sim',
            ),
            DeclareLaunchArgument(
                PARAMS_FILE_ARGUMENTS['positioner_controller'],
                default_value=str(config / 'positioner_controller.yaml'),
                description='params YAML of positioner_controller (e.g. the autotune save_to)',
            ),
            DeclareLaunchArgument(
                PARAMS_FILE_ARGUMENTS['positioner_autotune'],
                default_value=str(config / 'positioner_autotune.yaml'),
                description='params YAML of positioner_autotune',
            ),
            Node(
                package='positioner_sim',
                executable='actuator_sim',
                namespace=namespace,
                condition=per_node,
                parameters=[
                    LaunchConfiguration(PARAMS_FILE_ARGUMENTS['actuator_sim']),
                    {
                        'actuator': actuator,
                        'real_time_factor': real_time_factor,
                        'publish_clock': use_sim_time,
                        'write_protect': write_protect,
                    },
                ],
            ),
            Node(
                package='positioner_controller',
                executable='positioner_controller',
                namespace=namespace,
                condition=per_node,
                parameters=[
                    LaunchConfiguration(PARAMS_FILE_ARGUMENTS['positioner_controller']),
                    {'use_sim_time': use_sim_time, 'write_protect': write_protect},
                ],
            ),
            Node(
                package='positioner_autotune',
                executable='positioner_autotune',
                namespace=namespace,
                condition=per_node,
                parameters=[
                    LaunchConfiguration(PARAMS_FILE_ARGUMENTS['positioner_autotune']),
                    {'use_sim_time': use_sim_time, 'write_protect': write_protect},
                ],
            ),
            OpaqueFunction(
                function=one_process_cell,
                condition=IfCondition(LaunchConfiguration('one_process')),
                args=[actuator, real_time_factor, use_sim_time, write_protect],
            ),
            Node(
                package='positioner_bringup',
                executable='bag_recorder',
                namespace=namespace,
                condition=IfCondition(NotEqualsSubstitution(record, '')),
                remappings=[('/clock', CLOCK_TOPIC)],  # the cell's clock, on sim time
                parameters=[
                    {
                        'output': ParameterValue(record, value_type=str),
                        'use_sim_time': use_sim_time,
                        'write_protect': write_protect,
                    }
                ],
            ),
            Node(
                package='positioner_bringup',
                executable='foxglove_bridge',
                namespace=namespace,
                condition=IfCondition(LaunchConfiguration('foxglove')),
                parameters=[
                    {
                        'namespace': ParameterValue(namespace, value_type=str),
                        'port': ParameterValue(
                            LaunchConfiguration('foxglove_port'), value_type=int
                        ),
                    }
                ],
            ),
        ]
    )
