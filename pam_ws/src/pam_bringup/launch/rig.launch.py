"""
The real rig: the PIC serial driver + tracker.

    ros2 launch pam_bringup rig.launch.py [port:=/dev/ttyUSB0] [sensor_rate:=56.5]
                                          [latency:=0.0249] [namespace:=left]

Needs a full ROS 2 Jazzy install (launch_ros); without one, start the same
nodes with `pam run` (see README.md). Parameters come from config/rig.yaml;
`port` overrides the driver's serial port, `sensor_rate` the rate the tracker
designs for (the link's frame rate, baud / 170), `latency` the sample-to-effect
time it leads by (both transmissions on the line). On Ctrl-C launch sends SIGINT
and the driver ramps the valve to its safe state before closing the port.
`pam rig --port PORT` does the same without a ROS install.

`namespace` runs the nodes under /NAMESPACE (``/left/joint_states``, ...);
rig.yaml's sections are keyed ``/**/NODE``, so they apply there too.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    rig_config = os.path.join(get_package_share_directory('pam_bringup'), 'config', 'rig.yaml')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the nodes (empty: the root)'),
        DeclareLaunchArgument('port', default_value='/dev/ttyUSB0',
                              description="the PIC's serial port"),
        # The link carries at most baud / 170 frames/s (56.5 at 9600 baud): the sensor
        # rate the tracker's discrete designs must assume on the real rig.
        DeclareLaunchArgument('sensor_rate', default_value='56.5',
                              description='sensor samples per second the driver delivers, Hz'),
        # Sample to effect over the link: the frame's transmission (the PIC reads, then sends),
        # the T### command's, and ~2 ms on the host (pam_core.driver.codec.link_latency(9600)).
        DeclareLaunchArgument('latency', default_value='0.0249',
                              description=('sample-to-setpoint-effect latency the tracker '
                                           'leads by, s')),
        Node(package='pam_driver', executable='driver', name='driver',
             namespace=namespace,
             parameters=[rig_config, {'port': LaunchConfiguration('port')}], output='screen'),
        Node(package='pam_controller', executable='tracker', name='tracker',
             namespace=namespace,
             parameters=[rig_config, {'sensor_rate': LaunchConfiguration('sensor_rate'),
                                      'latency': LaunchConfiguration('latency')}],
             output='screen'),
    ])
