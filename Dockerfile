# syntax=docker/dockerfile:1
# VITaL Lab on a stock ROS 2 Jazzy (Ubuntu 24.04: Python 3.12, NumPy 1.26): builds ros_ws and, by
# default, records one demonstration episode with the image's own ROS.
#
#   docker build -t vital-lab .
#   docker run --rm -v "$PWD/bags:/vital/bags" vital-lab        # one usb_plug episode -> ./bags/usb_plug/
#   docker run --rm -it vital-lab bash                          # a shell with vital, the nodes and ros2
#   docker run --rm -it vital-lab ros2 launch vital_nodes lab.launch.py task:=cube_stack record:=true
#
# One Python: the image's. The project lives in a virtual environment that sees the system's site
# packages (/opt/vital, --system-site-packages, first on PATH), so rclpy, the message packages,
# tf2_msgs and NumPy 1.26 are the image's own, and pip adds only what ROS does not ship: MuJoCo,
# OpenCV 4.10 (the newest that takes NumPy 1.26), rosbags, mcap, websockets and, for policy_node and
# training, the `learning` extra with the CPU build of torch. The ros-jazzy-* PyPI wheels that this
# project's own environment uses are left out: they would shadow /opt/ros. colcon builds ros_ws with
# the venv's Python (so the installed executables run in it), skipping ros_ws/src/tf2_msgs, which
# exists for machines without a ROS install. `ros2 run vital_nodes <node>` and `ros2 launch
# vital_nodes lab.launch.py` then run with the image's ROS; the launch file imports no torch.
#
# Not built in the project's CI (no image registry there); written against ros:jazzy-ros-base. What is
# tested is the same combination outside Docker: `make test-py312` runs the ROS graph's tests on
# Python 3.12 with NumPy 1.26 and OpenCV 4.10 (constraints/py312-jazzy.txt), without torch.
FROM ros:jazzy-ros-base

ENV DEBIAN_FRONTEND=noninteractive \
    MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    PIP_NO_CACHE_DIR=1 \
    VIRTUAL_ENV=/opt/vital \
    PATH=/opt/vital/bin:$PATH

# venv + pip for the system Python, EGL + Mesa for offscreen rendering, rosbag2's MCAP plugin, colcon
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-venv python3-pip libegl1 libgl1-mesa-dri \
        ros-jazzy-rosbag2-storage-mcap python3-colcon-common-extensions \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /vital
# dependencies first, so that code changes rebuild only the layers below
COPY pyproject.toml README.md ./
COPY constraints/ constraints/
RUN python3 -m venv --system-site-packages /opt/vital \
 && pip install -q --upgrade pip \
 && pip install -q --index-url https://download.pytorch.org/whl/cpu "torch==2.13.0" \
 && python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
deps = p['dependencies'] + sum((p['optional-dependencies'][x] for x in ('learning', 'interchange', 'test')), []); \
print('\n'.join(d for d in deps if not d.startswith(('ros-jazzy-', 'colcon-'))))" > /tmp/requirements.txt \
 && pip install -q -c constraints/py312-jazzy.txt -r /tmp/requirements.txt

COPY . .
RUN pip install -q --no-deps -e . \
 && . /opt/ros/jazzy/setup.sh \
 && cd ros_ws && python -m colcon build --packages-skip tf2_msgs

# every command runs with the image's ROS and the workspace sourced (the base image's entrypoint
# sources /opt/ros/jazzy only)
COPY <<'ENTRY' /usr/local/bin/vital-entrypoint
#!/bin/bash
source /opt/ros/jazzy/setup.bash
source /vital/ros_ws/install/local_setup.bash
exec "$@"
ENTRY
RUN chmod +x /usr/local/bin/vital-entrypoint \
 && echo 'source /opt/ros/jazzy/setup.bash && source /vital/ros_ws/install/local_setup.bash' >> /etc/bash.bashrc
ENTRYPOINT ["/usr/local/bin/vital-entrypoint"]
CMD ["vital", "bringup", "--task", "usb_plug", "--record", "--episodes", "1", "--out", "/vital/bags"]
