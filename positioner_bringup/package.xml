<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>positioner_bringup</name>
  <version>0.1.0</version>
  <description>Cell runner, bag recorder, parameter files, launch file and the positioner command line.</description>
  <maintainer email="positioner@example.org">positioner maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>  <!-- the player's clock -->
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- not imported: the recorder loads the message classes of its DEFAULT_TOPICS by their type names -->
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>positioner_msgs</exec_depend>
  <exec_depend>positioner_runtime</exec_depend>
  <exec_depend>positioner_sim</exec_depend>
  <exec_depend>positioner_controller</exec_depend>
  <exec_depend>positioner_autotune</exec_depend>
  <exec_depend>positioner_bags</exec_depend>
  <exec_depend>positioner_lab</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>  <!-- rosdep installs rosbags from PyPI (pip) -->
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>  <!-- rosdep installs foxglove-sdk from PyPI (pip) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-aiohttp</exec_depend>  <!-- positioner hmi's web server -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
