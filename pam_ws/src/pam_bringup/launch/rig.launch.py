"""
The real rig: the PIC serial driver + tracker.

    ros2 launch pam_bringup rig.launch.py [port:=/dev/ttyUSB0] [baud:=9600] [namespace:=left]

Needs a full ROS 2 Jazzy install (launch_ros); without one, start the same
nodes with `pam run` (see README.md). Parameters come from config/rig.yaml;
`port` overrides the driver's serial port, `baud` its baud rate (default:
rig.yaml's). The tracker designs for what that baud implies, as `pam rig`
does: `sensor_rate` (the frames the line carries, baud / 170) and `latency`
(both transmissions on the line plus the host's allowance), from
``pam_core.driver.codec.link_figures``. On Ctrl-C launch sends SIGINT and the
driver ramps the valve to its safe state before closing the port.
`pam rig --port PORT` does the same without a ROS install.

`namespace` runs the nodes under /NAMESPACE (``/left/joint_states``, ...);
rig.yaml's sections are keyed ``/**/NODE``, so they apply there too.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitution import Substitution
from launch.substitutions import LaunchConfiguration
from launch.utilities import perform_substitutions
from launch_ros.actions import Node

from pam_bringup.rig import configured_baud, tracker_link_parameters


class LinkValue(Substitution):
    """
    The driver's ``baud``, or a tracker parameter it implies, at launch time.

    ``name`` is ``baud`` (the ``baud`` argument, else rig.yaml's) or one of
    ``tracker_link_parameters``' names (``sensor_rate``, ``latency``): the one
    function `pam rig` uses too.
    """

    def __init__(self, name, baud, rig_config):
        super().__init__()
        self.name, self.baud, self.rig_config = name, baud, rig_config

    def perform(self, context):
        given = perform_substitutions(context, [self.baud]).strip()
        baud = int(given) if given else configured_baud([self.rig_config])
        return str(baud) if self.name == 'baud' else \
            repr(tracker_link_parameters(baud)[self.name])


def generate_launch_description():
    rig_config = os.path.join(get_package_share_directory('pam_bringup'), 'config', 'rig.yaml')
    namespace = LaunchConfiguration('namespace')
    baud = LaunchConfiguration('baud')
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the nodes (empty: the root)'),
        DeclareLaunchArgument('port', default_value='/dev/ttyUSB0',
                              description="the PIC's serial port"),
        DeclareLaunchArgument('baud', default_value='',
                              description="serial baud rate (empty: rig.yaml's driver baud)"),
        Node(package='pam_driver', executable='driver', name='driver',
             namespace=namespace,
             parameters=[rig_config, {'port': LaunchConfiguration('port'),
                                      'baud': LinkValue('baud', baud, rig_config)}],
             output='screen'),
        Node(package='pam_controller', executable='tracker', name='tracker',
             namespace=namespace,
             parameters=[rig_config,
                         {'sensor_rate': LinkValue('sensor_rate', baud, rig_config),
                          'latency': LinkValue('latency', baud, rig_config)}],
             output='screen'),
    ])
