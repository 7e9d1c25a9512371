"""DDS isolation: two test sessions (two ROS_DOMAIN_IDs, as conftest claims them) never see each other.

A publisher in a second claimed domain (the ``spare_domain_id`` fixture)
stands for another `make test` running at the same time; a publisher in the
session's own domain is the control that shows discovery works.
"""
from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import yaml

from helpers import spin_until

pytestmark = pytest.mark.integration

TESTS = Path(__file__).resolve().parents[1]
PAM = TESTS.parent / ".venv" / "bin" / "pam"
PUBLISHER = TESTS / "publisher.py"


def test_other_domain_is_invisible_while_own_domain_is_seen(ros_process, rclpy_node, spare_domain_id):
    prefix = f"/pamtest_iso_{uuid.uuid4().hex[:8]}"
    other_env = {**os.environ, "ROS_DOMAIN_ID": str(spare_domain_id)}
    # The same topic name in both domains, with different types; and one topic each.
    other = ros_process(argv=[sys.executable, PUBLISHER, f"{prefix}/shared", f"{prefix}/other_only",
                              "--kind", "joint_state", "--rate", "10"], env=other_env, name="other-domain")
    own = ros_process(argv=[sys.executable, PUBLISHER, f"{prefix}/shared", f"{prefix}/own_only",
                            "--kind", "float64", "--rate", "10"], name="own-domain")
    assert other.wait_for_output("publishing", 30) and own.wait_for_output("publishing", 30)

    def graph():
        return dict(rclpy_node.get_topic_names_and_types())

    assert spin_until(rclpy_node, lambda: f"{prefix}/own_only" in graph(), timeout=60), \
        "the session's own publisher was never discovered"
    spin_until(rclpy_node, lambda: f"{prefix}/other_only" in graph(), timeout=3.0)  # give a leak time to show
    seen = graph()
    assert f"{prefix}/other_only" not in seen
    assert seen[f"{prefix}/shared"] == ["std_msgs/msg/Float64"]

    # Two `pam topic echo` at once, one per domain, on the same name: each gets its own domain's type.
    echoes = {
        "own": subprocess.Popen([PAM, "topic", "echo", f"{prefix}/shared", "--once", "--timeout", "60"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
        "other": subprocess.Popen([PAM, "topic", "echo", f"{prefix}/shared", "--once", "--timeout", "60"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=other_env),
    }
    docs = {}
    try:
        for name, popen in echoes.items():
            out, err = popen.communicate(timeout=90)
            assert popen.returncode == 0, f"{name}: {err}"
            assert out.endswith("---\n")
            docs[name] = yaml.safe_load(out[:-4])
    finally:
        for popen in echoes.values():
            if popen.poll() is None:
                popen.kill()
                popen.wait()
    assert list(docs["own"]) == ["data"]
    assert docs["other"]["name"] == ["muscle", "elbow"]


def test_spare_domain_differs_from_the_sessions(spare_domain_id):
    assert spare_domain_id != int(os.environ["ROS_DOMAIN_ID"])
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
