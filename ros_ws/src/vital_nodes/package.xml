<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vital_nodes</name>
  <version>0.1.0</version>
  <description>
    ROS 2 nodes of the simulated VITaL lab: a Franka Panda under Cartesian impedance control in
    MuJoCo, six realsense-like cameras, a simulated GelSight Mini, VR-style teleoperation, an
    episode recorder (rosbag2 MCAP) and bag replay. Standard message types only.
  </description>
  <maintainer email="vital-lab@example.org">VITaL Lab</maintainer>
  <license>Apache-2.0</license>

  <!-- The Python libraries under the nodes (vital, sim_bridge: MuJoCo, numpy, OpenCV, rosbags, mcap,
       websockets) are the pip package at the repository root; rosdep has no keys for them. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
