"""The nodes without learning, the launch file's imports and the commands that record run without the
learning extra (torch and the rest): a stock ROS 2 install gets them from the base dependencies."""

import subprocess
import sys
import textwrap

from vital.cli import LEARNING_MODULES

BLOCK = f"import sys\nfor name in {LEARNING_MODULES!r}:\n    sys.modules[name] = None  # importing it fails\n"


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=120)


def test_the_nodes_without_learning_and_the_launch_files_imports_need_no_torch():
    done = run("""
        import vital_nodes.bringup  # all that lab.launch.py imports of the project
        for node in ("sim_node", "camera_node", "gelsight_node", "teleop_node", "recorder_node", "replay_node",
                     "monitor_node"):
            __import__(f"vital_nodes.{node}")
        from vital.io.collect import collect
        print("ok")
    """)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_a_learning_command_without_the_extra_says_what_to_install(tmp_path):
    done = run(f"""
        from vital_nodes.cli import main
        raise SystemExit(main(["train", "act", "--bags", "{tmp_path}", "--modality", "vision", "--encoders", "none",
                               "--out", "{tmp_path / 'p.pt'}"]))
    """)
    assert done.returncode == 2, done.stderr
    assert "`vital train` needs the learning extra (torch is not installed): pip install 'vital-lab[learning]'" \
        in done.stderr and "Traceback" not in done.stderr


def test_each_tested_version_set_satisfies_the_declared_ranges():
    """constraints/py311.txt (this environment) and constraints/py312-jazzy.txt (a stock Jazzy's) pin
    versions inside pyproject's ranges, so either installs with the same pyproject.toml."""
    import tomllib
    from pathlib import Path

    from packaging.requirements import Requirement

    root = Path(__file__).parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    declared = {Requirement(r).name.lower(): Requirement(r) for r in project["dependencies"]}
    for name in ("py311.txt", "py312-jazzy.txt"):
        pins = [Requirement(line) for line in (root / "constraints" / name).read_text().splitlines()
                if line.strip() and not line.startswith("#")]
        assert pins, name
        for pin in pins:
            (version,) = [spec.version for spec in pin.specifier]
            assert pin.name.lower() in declared, (name, pin.name)
            assert declared[pin.name.lower()].specifier.contains(version), (name, str(pin))
    assert not any(r.startswith(("torch", "diffusers")) for r in project["dependencies"])  # the learning extra's
