<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>sky_filter_ros</name>
  <version>0.4.0</version>
  <description>Removes sky keypoints from the ORB features of fisheye cameras for vSLAM: a node
    that republishes the non-sky keypoints with their descriptors and a debug overlay.</description>
  <maintainer email="maintainers@sky-filter-ros.invalid">sky_filter_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- the compiled kernels (sky_filter_ros/filter/_*_kernel.c: the forest walk, the patch
       statistics, the blend): Python's headers and the C compiler colcon finds; without them
       the package builds and runs them in numpy -->
  <build_depend>python3-dev</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-joblib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- sky-filter bag process / play; rosbags itself is not packaged by apt:
       pip install rosbags==0.11.9 (README, "On a robot") -->
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
