<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ff_tools</name>
  <version>0.1.0</version>
  <description>Tooling of the force-feedback cell: MCAP bag writer/reader/recovery and recorder node, cell client, process supervision and the cell's children, metrics, the benchmark library and test oracles.</description>
  <maintainer email="ffcell@example.com">Force-feedback cell team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ff_interfaces</exec_depend>
  <exec_depend>ff_shutdown</exec_depend>
  <exec_depend>ff_control</exec_depend>
  <exec_depend>kawasaki_bridge</exec_depend>
  <exec_depend>netft_node</exec_depend>
  <exec_depend>sim_cell</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
