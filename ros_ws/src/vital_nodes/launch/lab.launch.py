"""The lab's node graph, as `vital bringup` starts it, for a ROS 2 install.

    ros2 launch vital_nodes lab.launch.py task:=usb_plug [operator:=scripted|vr|none] [record:=true]
        [out:=bags] [seed:=0] [pad:=train] [height:=240] [width:=320] [camera_processes:=2]
        [episodes:=0] [real_time:=true] [use_sim_time:=false] [params_file:=<share>/config/lab.yaml]

The launch arguments are the fields of vital_nodes.bringup.BringupConfig and the processes come from
vital_nodes.bringup.node_specs, so both start the same graph; each node also gets params_file (node
defaults, overridden by the launch arguments). real_time:=false use_sim_time:=true runs the sim in
lockstep with its commander, every other node on its /clock. ros2 launch gives nodes no terminal, so
operator:=keyboard starts the graph without teleop: run the keyboard teleop in its own terminal with
`ros2 run vital_nodes teleop_node --ros-args -p operator:=keyboard`.
"""

import dataclasses
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from vital_nodes.bringup import BringupConfig, node_specs

FIELDS = dataclasses.fields(BringupConfig)


def _value(field: dataclasses.Field, text: str):
    """A launch argument's text as the BringupConfig field's type (annotations are strings)."""
    if field.type == "bool":
        if text.lower() not in ("true", "false"):
            raise ValueError(f"launch argument {field.name}:={text!r} must be true or false")
        return text.lower() == "true"
    return int(text) if field.type == "int" else text


def _graph(context):
    given = {f.name: _value(f, LaunchConfiguration(f.name).perform(context)) for f in FIELDS}
    params_file = LaunchConfiguration("params_file").perform(context)
    specs = node_specs(BringupConfig(**given))
    keyboard = given["operator"] == "keyboard"
    if keyboard:
        del specs["teleop"]
    actions = [Node(package="vital_nodes", executable=spec.executable, name=spec.name, output="screen",
                    parameters=[params_file, spec.params])
               for spec in specs.values()]
    if keyboard:
        actions.append(LogInfo(msg="operator:=keyboard: run `ros2 run vital_nodes teleop_node --ros-args "
                                   "-p operator:=keyboard` in a terminal of its own"))
    return actions


def generate_launch_description() -> LaunchDescription:
    arguments = [DeclareLaunchArgument(f.name, **({} if f.default is dataclasses.MISSING
                                                  else {"default_value": str(f.default).lower()
                                                        if isinstance(f.default, bool) else str(f.default)}))
                 for f in FIELDS]
    share = get_package_share_directory("vital_nodes")
    arguments.append(DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "lab.yaml")))
    return LaunchDescription([*arguments, OpaqueFunction(function=_graph)])
