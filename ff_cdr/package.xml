<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ff_cdr</name>
  <version>0.1.0</version>
  <description>The cell's header-stamped high-rate messages (WrenchStamped, JointMoments) packed as and read from their CDR wire form with one struct call each, for raw publishers and subscriptions (pure Python, no rclpy).</description>
  <maintainer email="ffcell@example.com">Force-feedback cell team</maintainer>
  <license>Apache-2.0</license>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
