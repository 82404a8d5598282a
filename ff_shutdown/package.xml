<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ff_shutdown</name>
  <version>0.1.0</version>
  <description>Orderly stop of the cell's node processes: SIGINT and SIGTERM only set a flag that the main loop polls (never an exception inside rclpy), and a time limit on the clean-up.</description>
  <maintainer email="ffcell@example.com">Force-feedback cell team</maintainer>
  <license>Apache-2.0</license>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
