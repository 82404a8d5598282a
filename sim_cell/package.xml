<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sim_cell</name>
  <version>0.1.0</version>
  <description>Simulated force-feedback cell: D71 emulator (TCP), Net F/T emulator (UDP + HTTP), contact and operator models.</description>
  <maintainer email="ffcell@example.com">Force-feedback cell team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ff_params</exec_depend>
  <exec_depend>ff_shutdown</exec_depend>
  <exec_depend>kawasaki_bridge</exec_depend>
  <exec_depend>netft_node</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
