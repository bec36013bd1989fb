"""ament_python package of the lab's nodes: `ros2 run vital_nodes <node>`, `ros2 launch vital_nodes lab.launch.py`.

The Python package ``vital_nodes`` here is a symlink to the repository's ``vital_nodes/``, so the
nodes are written once. A symlink rather than ``package_dir={"vital_nodes": "../../../vital_nodes"}``
because colcon's ``--symlink-install`` links each package_dir entry into the build folder by that
relative path, which escapes the build folder; with the symlink, setuptools and colcon both see an
ordinary package layout in either mode. The libraries under the nodes (``vital``, ``sim_bridge``)
come from the project's own install (``pip install .`` at the repository root), as a pip dependency
that rosdep has no key for.
"""

from glob import glob

from setuptools import setup

PACKAGE = "vital_nodes"
NODES = ("sim_node", "camera_node", "gelsight_node", "teleop_node", "recorder_node", "replay_node", "monitor_node",
         "policy_node")

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    package_data={PACKAGE: ["webxr.html", "fastdds_profile.xml"]},  # the VR page teleop_node serves; the DDS profile
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="VITaL Lab",
    maintainer_email="vital-lab@example.org",
    description="ROS 2 nodes of the simulated VITaL lab: Panda, cameras, GelSight, teleop, recorder, replay",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{node} = {PACKAGE}.{node}:main" for node in NODES]},
)
