<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flexarm_ros</name>
  <version>0.1.0</version>
  <description>
    Model-based design of a flexible-arm motion stage (Goubej et al., Appl. Sci. 2021, 11, 3689):
    Euler-Bernoulli and modal reduced-order models, a ROM simulator node, multisine identification,
    a PI + notch + low-pass velocity controller and an H-infinity region PI tuner.
  </description>
  <maintainer email="flexarm@example.com">flexarm_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Keys of ros/rosdistro rosdep/python.yaml; the "-pip" keys install the PyPI package. -->
  <!-- Bags: rosbags reads and writes rosbag2 (MCAP, sqlite3). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- MCAP records: mcap has no rosdep key of its own; mcap-ros2-support (pip) installs mcap,
       and mcap installs lz4 and zstandard (compressed chunks), which have no Python keys. -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- python-control (import control): Kalman decomposition, minimal realisations; its
       minreal needs slycot (SLICOT tb01pd). -->
  <exec_depend>python-control-pip</exec_depend>
  <exec_depend>python-slycot-pip</exec_depend>
  <!-- drive_bridge: CANopen CiA 402 (canopen, pip) over python-can. -->
  <exec_depend>canopen-pip</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <!-- fmpy (FMI 2.0 headers for the FMU of `flexarm model export`) has no rosdep key: it is
       installed from PyPI (pip install fmpy, as requirements/requirements.txt does); only FMU
       export needs it, and export_fmu says so when it is missing. -->
  <!-- exudyn has no rosdep key either and is installed from PyPI (pip install exudyn==1.13.6,
       requirements/constraints.txt): the multibody "bench arm" backend of plant_sim
       (model.kind: multibody) needs it; the ROM backend, the default, does not import it. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
