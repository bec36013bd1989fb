# syntax=docker/dockerfile:1
# VITaL Lab on ROS 2 Jazzy: builds ros_ws and, by default, records one demonstration episode.
#
#   docker build -t vital-lab .
#   docker run --rm -v "$PWD/bags:/vital/bags" vital-lab        # one usb_plug episode -> ./bags/usb_plug/
#   docker run --rm -it vital-lab bash                          # a shell with vital, the nodes and ros2
#
# Two Pythons, kept apart. The project is pinned to Python 3.11, NumPy 2 and the ros-jazzy-* PyPI
# wheels it is tested with; the image's ROS (Ubuntu 24.04) is Python 3.12 with NumPy 1, whose compiled
# message modules NumPy 2 cannot load. So the project and the nodes live in a Python 3.11 virtual
# environment (/opt/vital, first on PATH) and colcon builds ros_ws from there, so that the installed
# executables run in it. The image's ROS supplies the command-line tools through /usr/local/bin/ros2,
# which sources /opt/ros/jazzy in a subshell: `ros2 bag info/play`, `ros2 topic`, `ros2 param` talk to
# the nodes over DDS, and `ros2 run vital_nodes <node>` starts the installed executable in the venv.
# `ros2 launch vital_nodes lab.launch.py` needs launch and the project in one Python, which this image
# cannot give: `vital bringup` starts the same graph.
#
# Not built in the project's CI (no image registry there); written against ros:jazzy-ros-base.
FROM ros:jazzy-ros-base

ENV DEBIAN_FRONTEND=noninteractive \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    PIP_NO_CACHE_DIR=1 \
    VIRTUAL_ENV=/opt/vital \
    PATH=/opt/vital/bin:$PATH

# Python 3.11 (deadsnakes), EGL + Mesa for offscreen rendering, rosbag2's MCAP plugin for `ros2 bag`
RUN apt-get update \
 && apt-get install -y --no-install-recommends software-properties-common \
 && add-apt-repository -y ppa:deadsnakes/ppa \
 && apt-get update \
 && apt-get install -y --no-install-recommends python3.11 python3.11-venv libegl1 libgl1-mesa-dri \
        ros-jazzy-rosbag2-storage-mcap \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /vital
# dependencies first, so that code changes rebuild only the layers below
COPY pyproject.toml README.md ./
RUN python3.11 -m venv /opt/vital \
 && pip install -q --upgrade pip \
 && pip install -q --index-url https://download.pytorch.org/whl/cpu "torch==2.13.0" \
 && python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['test']))" > /tmp/requirements.txt \
 && pip install -q -r /tmp/requirements.txt

COPY . .
RUN pip install -q --no-deps -e . \
 && cd ros_ws && colcon build

COPY <<'ROS2' /usr/local/bin/ros2
#!/bin/bash
# the image's ros2 CLI in its own environment; `ros2 run vital_nodes X` runs X in the project's venv
install=/vital/ros_ws/install
if [ "$1" = run ] && [ "$2" = vital_nodes ]; then
    shift 2
    exe=$1
    shift
    source $install/local_setup.bash  # the workspace alone: AMENT_PREFIX_PATH and its PYTHONPATH
    exec "$install/vital_nodes/lib/vital_nodes/$exe" "$@"
fi
source /opt/ros/jazzy/setup.bash
source $install/local_setup.bash
exec /opt/ros/jazzy/bin/ros2 "$@"
ROS2
RUN chmod +x /usr/local/bin/ros2

# the base image's entrypoint sources /opt/ros/jazzy, whose Python 3.12 paths would shadow the venv's
ENTRYPOINT []
CMD ["vital", "bringup", "--task", "usb_plug", "--record", "--episodes", "1", "--out", "/vital/bags"]
