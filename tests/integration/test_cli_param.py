"""`pam param` against running nodes: a settings node under /left, and the sim."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import PAM

pytestmark = pytest.mark.integration

SETTINGS_NODE = Path(__file__).resolve().parents[1] / "settings_node.py"
NODE = "/left/example"


def pam(*args, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(PAM), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def start_example(ros_process, *ros_args):
    node = ros_process(argv=[sys.executable, SETTINGS_NODE, "--ros-args", "-r", "__ns:=/left",
                             *ros_args], name="example")
    assert node.wait_for_output("ready", 60), node.output()
    return node


def wait_listed(node_name: str, parameter: str,
                deadline: float = 60.0) -> subprocess.CompletedProcess:
    """`pam param list NODE` once discovery has found the node (each try is bounded)."""
    end = time.monotonic() + deadline
    while True:
        done = pam("param", "list", node_name, "--timeout", "10")
        if done.returncode == 0 or time.monotonic() > end:
            assert f"  {parameter}" in done.stdout, done.stdout + done.stderr
            return done


def test_list_get_set_describe_on_a_namespaced_node(ros_process):
    node = start_example(ros_process)
    listed = wait_listed(NODE, "amplitude")
    names = [line.strip() for line in listed.stdout.splitlines()]
    assert {"amplitude", "rate", "mode", "coefficients", "use_sim_time"} <= set(names)
    assert names == sorted(names)

    got = pam("param", "get", "left/example", "amplitude")
    assert (got.returncode, got.stdout.strip()) == (0, "Double value is: 0.01"), got.stderr

    done = pam("param", "set", NODE, "amplitude", "0.02")
    assert (done.returncode, done.stdout.strip()) == (0, "Set parameter successful"), done.stderr
    assert node.wait_for_output("parameter amplitude: 0.01 -> 0.02", 30), node.output()
    assert pam("param", "get", NODE, "amplitude", "--hide-type").stdout.strip() == "0.02"

    done = pam("param", "set", NODE, "amplitude", "0")      # an integer: sent as 0.0
    assert done.returncode == 0, done.stderr
    assert pam("param", "get", NODE, "amplitude").stdout.strip() == "Double value is: 0.0"

    for args, words in ((("rate", "100.0"), "read-only"),
                        (("amplitude", "0.5"), "out of range"),
                        (("mode", "medium"), "mode must be one of: fast, slow"),
                        (("harmonics", "2.5"), "Wrong parameter type"),
                        (("amplitde", "0.01"), "unknown parameter 'amplitde' "
                                               "(did you mean 'amplitude'?)"),
                        (("amplitude", "{a: 1}"), "'{a: 1}' is a mapping"),    # no traceback
                        (("mode", "{a: 1}"), "mode must be one of: fast, slow"),
                        (("use_sim_time", "true"), "read-only parameter: use_sim_time")):
        done = pam("param", "set", NODE, *args)
        assert done.returncode == 1, (args, done.stdout)
        assert done.stderr.startswith("Setting parameter failed: ") and words in done.stderr, \
            (args, done.stderr)
        assert done.stderr.count("\n") == 1, done.stderr
    done = pam("param", "set", NODE, "amplitude", "1e-3")   # a double, as -p reads it
    assert done.returncode == 0, done.stderr
    assert pam("param", "get", NODE, "amplitude").stdout.strip() == "Double value is: 0.001"
    assert pam("param", "set", NODE, "mode", "slow").returncode == 0
    refused = pam("param", "set", NODE, "amplitude", "0.022")   # the node's own cross rule
    assert refused.returncode == 1 and "slow mode is limited to 0.02 m" in refused.stderr

    described = pam("param", "describe", NODE, "amplitude", "rate")
    assert described.returncode == 0, described.stderr
    text = described.stdout
    assert "Parameter name: amplitude\n  Type: double\n  Description: Half the peak" in text
    assert "    Max value: 0.025" in text and "Additional constraints: unit: m" in text
    rate = text[text.index("Parameter name: rate"):]
    assert "    Read only: true" in rate and "unit: Hz" in rate
    missing = pam("param", "get", NODE, "sensr_rate")
    assert missing.returncode == 1 and "unknown parameter 'sensr_rate'" in missing.stderr


def test_dump_loads_back_with_params_file(ros_process, tmp_path):
    node = start_example(ros_process, "-p", "harmonics:=12")
    wait_listed(NODE, "harmonics")
    assert pam("param", "set", NODE, "dither", "false").returncode == 0
    assert pam("param", "set", NODE, "mode", "slow").returncode == 0
    dumped = pam("param", "dump", NODE)
    assert dumped.returncode == 0, dumped.stderr
    document = yaml.safe_load(dumped.stdout)
    body = document[NODE]["ros__parameters"]
    assert (body["harmonics"], body["dither"], body["mode"]) == (12, False, "slow")
    assert body["coefficients"] == [-0.0625, 0.025]
    params_file = tmp_path / "example.yaml"
    params_file.write_text(dumped.stdout)
    node.stop()

    again = start_example(ros_process, "--params-file", params_file)
    wait_listed(NODE, "harmonics")
    assert pam("param", "dump", NODE).stdout == dumped.stdout
    assert "parameter error" not in again.output()


def test_load_sets_a_files_values_and_delete_is_refused_as_ros2_says(ros_process, tmp_path):
    node = start_example(ros_process)
    wait_listed(NODE, "amplitude")
    params_file = tmp_path / "load.yaml"
    params_file.write_text(f"{NODE}:\n  ros__parameters:\n    amplitude: 0.02\n    harmonics: 12\n"
                           "    rate: 100.0\n/**:\n  ros__parameters:\n    mode: slow\n")
    loaded = pam("param", "load", NODE, params_file)
    assert loaded.returncode == 1, loaded.stdout + loaded.stderr   # rate is read-only
    assert set(loaded.stdout.splitlines()) == {"Set parameter amplitude successful",
                                               "Set parameter harmonics successful",
                                               "Set parameter mode successful"}, loaded.stdout
    assert loaded.stderr.startswith("Set parameter rate failed: ") and \
        "read-only" in loaded.stderr, loaded.stderr
    assert node.wait_for_output("parameter harmonics: 8 -> 12", 30), node.output()
    assert pam("param", "get", NODE, "mode", "--hide-type").stdout.strip() == "slow"
    no_wildcard = pam("param", "load", NODE, params_file, "--no-use-wildcard")
    assert "mode" not in no_wildcard.stdout + no_wildcard.stderr

    deleted = pam("param", "delete", NODE, "amplitude")
    assert deleted.returncode == 1 and deleted.stdout == ""
    assert deleted.stderr == "Deleting parameter failed: Static parameter cannot be undeclared\n"
    assert pam("param", "get", NODE, "amplitude").stdout.strip() == "Double value is: 0.02"
    unknown = pam("param", "delete", NODE, "amplitde")
    assert unknown.returncode == 1 and unknown.stderr.startswith("Deleting parameter failed: ")
    assert "did you mean 'amplitude'?" in unknown.stderr, unknown.stderr


def test_list_get_dump_on_the_sim(ros_process, tmp_path):
    sim = ros_process("pam_sim", "sim")
    wait_listed("/sim", "sensor_rate")
    got = pam("param", "get", "sim", "sensor_rate")
    assert got.returncode == 0 and got.stdout.strip() == "Double value is: 500.0", got.stderr
    dumped = pam("param", "dump", "/sim")
    assert dumped.returncode == 0, dumped.stderr
    body = yaml.safe_load(dumped.stdout)["/sim"]["ros__parameters"]
    assert body["max_pressure"] == 6.0e5 and body["sensor_rate"] == 500.0
    params_file = tmp_path / "sim.yaml"
    params_file.write_text(dumped.stdout.replace("sensor_rate: 500.0", "sensor_rate: 250.0"))
    sim.stop()
    ros_process("pam_sim", "sim", "--ros-args", "--params-file", params_file)
    wait_listed("/sim", "sensor_rate")
    assert pam("param", "get", "/sim", "sensor_rate").stdout.strip() == "Double value is: 250.0"


def test_a_missing_node_is_one_line_and_exit_1_within_the_timeout():
    for verb in (["list", "/nosuch"], ["get", "/nosuch", "x"], ["set", "/nosuch", "x", "1"],
                 ["describe", "/nosuch", "x"], ["dump", "/nosuch"], ["delete", "/nosuch", "x"]):
        started = time.monotonic()
        done = pam("param", *verb, "--timeout", "2", timeout=60)
        assert done.returncode == 1, (verb, done.stdout, done.stderr)
        assert "node /nosuch not found (waited 2 s)" in done.stderr, done.stderr
        assert done.stderr.count("\n") == 1 and done.stdout == "", done.stderr
        assert time.monotonic() - started < 45
