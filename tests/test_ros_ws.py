"""ros_ws builds with colcon, and the installed executables (what `ros2 run vital_nodes <node>` runs)
start, talk over DDS and stop cleanly on SIGINT."""

import ast
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from vital.io import bags
from vital.io import topics as t

from ros_procs import start, wait_for

ROOT = Path(__file__).parents[1]
ROS_WS = ROOT / "ros_ws"
PACKAGE = ROS_WS / "src" / "vital_nodes"
NODES = sorted(p.stem for p in (ROOT / "vital_nodes").glob("*_node.py"))


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    """`colcon build` of ros_ws into a temporary folder; its install/ folder."""
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    base = tmp_path_factory.mktemp("colcon")
    done = subprocess.run([colcon, "--log-base", str(base / "log"), "build", "--base-paths", str(ROS_WS),
                           "--build-base", str(base / "build"), "--install-base", str(base / "install")],
                          cwd=base, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"})
    assert done.returncode == 0, done.stdout + done.stderr
    return base / "install"


def ros2_run(install, executable, *args, **kwargs):
    """The installed executable in a shell that sourced the workspace, as `ros2 run` would start it."""
    command = f'. "{install}/local_setup.sh" && exec "{install}/vital_nodes/lib/vital_nodes/{executable}" "$@"'
    return start(["sh", "-c", command, executable, "--ros-args", *args], **kwargs)


def declared_defaults(module: str) -> dict:
    """``name: default`` of each ``declare_parameter("name", <literal>)`` in vital_nodes/<module>.py."""
    tree = ast.parse((ROOT / "vital_nodes" / f"{module}.py").read_text())
    out = {}
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "attr", "") == "declare_parameter":
            try:
                out[call.args[0].value] = ast.literal_eval(call.args[1])
            except ValueError:
                out[call.args[0].value] = None  # not a literal (e.g. the camera names)
    return out


def test_parameter_file_names_declared_parameters_with_their_types():
    """lab.yaml sets only parameters the nodes declare, each with its declared type (ROS refuses a
    value of another type); its values are configuration and may differ from the code's defaults."""
    sections = yaml.safe_load((PACKAGE / "config" / "lab.yaml").read_text())
    assert {"sim_node", "camera_node", "gelsight_node", "teleop_node", "recorder_node"} <= set(sections)
    for section, body in sections.items():
        module = section.rstrip("_0123456789")  # camera_node_0 -> camera_node
        declared = declared_defaults(module)
        for name, value in body["ros__parameters"].items():
            assert name in declared, f"{section}: {name} is not a parameter of {module}"
            if declared[name] is not None:
                assert type(value) is type(declared[name]), \
                    f"{section}: {name} is {value!r} here, a {type(declared[name]).__name__} in {module}"


def test_install_has_every_node_launch_file_and_parameters(install):
    share = install / "vital_nodes" / "share" / "vital_nodes"
    for node in NODES:
        assert os.access(install / "vital_nodes" / "lib" / "vital_nodes" / node, os.X_OK), node
    assert (share / "package.xml").is_file() and (share / "launch" / "lab.launch.py").is_file()
    assert (share / "config" / "lab.yaml").is_file()
    assert list((install / "vital_nodes" / "lib").glob("python3*/site-packages/vital_nodes/webxr.html")), \
        "the VR teleop page is not installed beside teleop_node"
    found = subprocess.run(["sh", "-c", f'. "{install}/local_setup.sh" && exec "{sys.executable}" -c '
                            '"from ament_index_python.packages import get_package_share_directory as g; '
                            "print(g('vital_nodes'))\""], capture_output=True, text=True)
    assert found.stdout.strip() == str(share), found.stderr


def test_installed_nodes_come_up_and_stop_cleanly(install, tmp_path):
    params = str(install / "vital_nodes" / "share" / "vital_nodes" / "config" / "lab.yaml")
    common = ("--params-file", params)
    out = tmp_path / "monitor.json"
    watched = [t.JOINT_STATES, t.camera_image("top"), t.TACTILE_STRAIN, t.GOAL_POSE, t.RECORDER_STATUS]
    procs = {
        "recorder": ros2_run(install, "recorder_node", *common, "-p", f"out:={tmp_path}",
                             "-p", f"topics:=['{t.JOINT_STATES}','{t.GOAL_POSE}']"),
        "monitor": ros2_run(install, "monitor_node", "-p", "topics:=[" + ",".join(f"'{x}'" for x in watched) + "]",
                            "-p", "duration:=120.0", "-p", f"out:={out}"),
        "teleop": ros2_run(install, "teleop_node", *common),
        "camera": ros2_run(install, "camera_node", *common, "-p", "cameras:=['top']", "-p", "height:=24",
                           "-p", "width:=32"),
        "gelsight": ros2_run(install, "gelsight_node", *common),
    }
    listeners = ",".join(f"'{name}_node'" for name in procs)  # the sim's first state waits for them
    procs["sim"] = ros2_run(install, "sim_node", *common, "-p", "task:=cube_stack",
                            "-p", f"wait_for_nodes:=[{listeners}]")
    episode = tmp_path / "cube_stack" / "episode_0000"
    wait_for(lambda: bags.salvageable(episode) > 0 if episode.is_dir() else False, 60,
             "the installed recorder to record what the installed sim and teleop publish")
    time.sleep(3.0)  # a few sensor frames to the monitor too, also on a loaded machine
    for p in procs.values():
        p.send_signal(signal.SIGINT)
    logs = {name: p.communicate(timeout=20)[0] for name, p in procs.items()}
    for name, p in procs.items():
        assert p.returncode == 0, (name, logs[name])
    seen = json.loads(out.read_text())
    assert all(seen[topic] for topic in watched), {topic: len(seen[topic]) for topic in watched}
    assert bags.read_metadata(episode)["custom_data"]["task"] == "cube_stack"  # closed on SIGINT

    replay = ros2_run(install, "replay_node", *common, "-p", f"bag:={episode}", "-p", "rate:=4.0")
    assert replay.wait(60) == 0, replay.stdout.read()


class _Recorded:
    """A stand-in for one launch API class: it keeps the arguments it was made with."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _launch_file(monkeypatch, tmp_path):
    """lab.launch.py loaded with stand-ins for the `launch` / `launch_ros` classes it uses (they come
    with a ROS install, not from PyPI; the Dockerfile's image runs the real `ros2 launch`)."""
    import types

    import ament_index_python.packages

    values: dict[str, str] = {}

    class LaunchConfiguration(_Recorded):
        def perform(self, context):
            return values[self.args[0]]

    modules = {"launch": {"LaunchDescription": _Recorded}, "launch.actions": {
        "DeclareLaunchArgument": _Recorded, "LogInfo": _Recorded, "OpaqueFunction": _Recorded},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration}, "launch_ros": {},
        "launch_ros.actions": {"Node": _Recorded}}
    for name, attributes in modules.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attributes))
    monkeypatch.setattr(ament_index_python.packages, "get_package_share_directory", lambda name: str(tmp_path))
    source = (PACKAGE / "launch" / "lab.launch.py").read_text()
    namespace: dict = {"__name__": "lab_launch"}
    exec(compile(source, "lab.launch.py", "exec"), namespace)
    return namespace, values


@pytest.mark.parametrize("given", [{"task": "usb_plug"}, {"task": "cube_stack", "record": "true", "operator": "vr",
                                                          "camera_processes": "3", "episodes": "2"},
                                   {"task": "rect_stack", "operator": "keyboard"}])
def test_the_launch_file_declares_bringups_arguments_and_starts_its_nodes(monkeypatch, tmp_path, given):
    """lab.launch.py's arguments are BringupConfig's fields with their defaults (plus params_file), and
    the nodes it starts are `vital_nodes.bringup.node_specs`' for the same arguments (less the
    keyboard teleop, which needs a terminal of its own)."""
    import dataclasses

    from vital_nodes.bringup import BringupConfig, node_specs

    namespace, values = _launch_file(monkeypatch, tmp_path)
    description = namespace["generate_launch_description"]()
    *arguments, graph = description.args[0]
    declared = {a.args[0]: a.kwargs.get("default_value") for a in arguments}
    fields = {f.name: f.default for f in dataclasses.fields(BringupConfig)}
    assert set(declared) == set(fields) | {"params_file"}
    for name, default in fields.items():
        expected = None if default is dataclasses.MISSING else str(default).lower() if isinstance(default, bool) \
            else str(default)
        assert declared[name] == expected, name
    assert declared["params_file"] == str(tmp_path / "config" / "lab.yaml")

    values.update({name: value for name, value in declared.items() if value is not None}, **given)
    actions = graph.kwargs["function"](context=None)
    nodes = {a.kwargs["name"]: a for a in actions if "executable" in a.kwargs}
    parse = {"str": str, "int": int, "bool": lambda text: text == "true"}  # the fields' annotations
    config = BringupConfig(**{f.name: parse[f.type](values[f.name]) for f in dataclasses.fields(BringupConfig)})
    specs = {spec.name: spec for key, spec in node_specs(config).items()
             if not (key == "teleop" and config.operator == "keyboard")}
    assert set(nodes) == set(specs)
    for name, spec in specs.items():
        assert nodes[name].kwargs["executable"] == spec.executable
        assert nodes[name].kwargs["parameters"] == [values["params_file"], spec.params]
    assert any("keyboard" in a.kwargs.get("msg", "") for a in actions) == (config.operator == "keyboard")
