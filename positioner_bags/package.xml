<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>positioner_bags</name>
  <version>0.1.0</version>
  <description>Rosbag2 bags as Jazzy writes them: type store, metadata, writer, repair, reader.</description>
  <maintainer email="positioner@example.org">positioner maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- not imported: the type store reads the interface definitions of INTERFACE_PACKAGES -->
  <exec_depend>positioner_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>  <!-- rosdep installs rosbags from PyPI (pip) -->
  <exec_depend>python3-lz4</exec_depend>  <!-- rosbags' too: lz4 MCAP chunks, read bounded -->

  <test_depend>python3-pytest</test_depend>
  <!-- The tests read bags with outside oracles too, Foxglove's mcap and mcap-ros2-support (PyPI, requirements.in). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
