"""Start the human_limits node with the package's parameter file.

Needs a full ROS 2 install (launch, launch_ros): ``ros2 launch human_limits_ros
human_limits.launch.py [params_file:=/path/to/params.yaml]``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.launch_description import LaunchDescription
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("human_limits_ros"), "config", "human_limits.yaml")
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file", default_value=default_params, description="Parameter file of the human_limits node"
            ),
            Node(
                package="human_limits_ros",
                executable="human_limits_node",
                name="human_limits",
                output="screen",
                parameters=[LaunchConfiguration("params_file")],
            ),
        ]
    )
