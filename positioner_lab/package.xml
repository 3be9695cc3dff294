<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>positioner_lab</name>
  <version>0.1.0</version>
  <description>Offline laboratory: closed-loop simulation in virtual time, the simulated expert, step tests, bag analysis and plots.</description>
  <maintainer email="positioner@example.org">positioner maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>positioner_sim</exec_depend>
  <exec_depend>positioner_controller</exec_depend>
  <exec_depend>positioner_autotune</exec_depend>
  <exec_depend>positioner_runtime</exec_depend>
  <exec_depend>positioner_bags</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>  <!-- rosdep installs rosbags from PyPI (pip) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
