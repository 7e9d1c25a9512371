"""
Simulated rig: sim + tracker, optionally the MCAP recorder.

    ros2 launch pam_bringup sim.launch.py [record:=true] [bag:=run.mcap] [namespace:=left]

Needs a full ROS 2 Jazzy install (launch_ros); without one, start the same
nodes with `pam run` (see README.md). sim and tracker take their parameters
from config/rig.yaml; the recorder records every topic (`-a`) to `bag`.

`namespace` runs the nodes under /NAMESPACE (``/left/joint_states``, ...);
rig.yaml's sections are keyed ``/**/NODE``, so they apply there too.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    rig_config = os.path.join(get_package_share_directory('pam_bringup'), 'config', 'rig.yaml')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the nodes (empty: the root)'),
        DeclareLaunchArgument('record', default_value='false',
                              description='also record every topic to an MCAP file'),
        DeclareLaunchArgument('bag', default_value='run.mcap',
                              description='the MCAP file the recorder writes'),
        Node(package='pam_sim', executable='sim', name='sim', namespace=namespace,
             parameters=[rig_config], output='screen'),
        Node(package='pam_controller', executable='tracker', name='tracker',
             namespace=namespace,
             parameters=[rig_config], output='screen'),
        # The recorder takes `pam bag record` arguments, not ROS parameters.
        Node(package='pam_bag', executable='recorder',
             arguments=['-a', '-o', LaunchConfiguration('bag')], output='screen',
             condition=IfCondition(LaunchConfiguration('record'))),
    ])
