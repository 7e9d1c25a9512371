"""`pam report` on a `pam rig` recording (emulated PIC, 9600 baud) against the ground truth.

The ground truth: the virtual PIC's noise-free ``/sim/joint_states`` at each answered
sample's stamp against the reference of that sample (``/tracker/controller_state``). Before
the controller state, the report paired the unstamped ``/tracker/reference`` by arrival and
said 0.6 mm where the truth was 0.24 mm (issue 22).
"""
from __future__ import annotations

import re
import signal
import subprocess
import time

import numpy as np
import pytest

from conftest import PAM

pytestmark = pytest.mark.integration

SETTLE = 3.0        # s: past the tracker's lead-in and the sample-rate measurement
RUN = 12.0          # s of the 1 Hz sine recorded


def pam(*args, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(PAM), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def start_pic(ros_process, link):
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}",
                      "-p", "baud:=9600.0")
    assert pic.wait_for_output("ready at", 60), pic.output()
    return pic


def ground_truth_rms(path, settle: float) -> tuple[float, int]:
    """Return (RMS of reference - true contraction at the same stamps, samples), m."""
    from mcap_ros2.decoder import DecoderFactory

    from pam_bag.reading import BagStream
    from pam_core.control.controller_state import decode

    factory, decoders = DecoderFactory(), {}
    rows = {"/tracker/controller_state": [], "/sim/joint_states": []}
    for message in BagStream(path):
        if message.topic not in rows:
            continue
        decoder = decoders.setdefault(message.channel.id, factory.decoder_for(
            message.channel.message_encoding, message.schema))
        msg = decoder(message.data)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if message.topic == "/sim/joint_states":
            rows[message.topic].append((stamp, msg.position[list(msg.name).index("muscle")]))
        else:
            rows[message.topic].append(
                (stamp, decode(msg.name, msg.position, msg.velocity, msg.effort).reference))
    state = np.array(sorted(rows["/tracker/controller_state"]))
    truth = np.array(sorted(rows["/sim/joint_states"]))
    assert len(state) > 100 and len(truth) > 100, {k: len(v) for k, v in rows.items()}
    t0 = state[0, 0]
    steady = state[state[:, 0] >= t0 + settle * 1e9]
    inside = steady[(steady[:, 0] >= truth[0, 0]) & (steady[:, 0] <= truth[-1, 0])]
    true_x = np.interp((inside[:, 0] - t0) / 1e9, (truth[:, 0] - t0) / 1e9, truth[:, 1])
    error = inside[:, 1] - true_x
    return float(np.sqrt(np.mean(error ** 2))), len(error)


def test_report_on_a_rig_recording_agrees_with_the_ground_truth(ros_process, tmp_path):
    link = tmp_path / "pic"
    start_pic(ros_process, link)
    rig = ros_process(argv=[PAM, "rig", "--port", link, "--baud", "9600", "--reference", "sine",
                            "--record", tmp_path / "run"], name="rig")
    assert rig.wait_for_output("[rig] running", 120), rig.output()
    time.sleep(SETTLE + RUN)
    rig.signal(signal.SIGINT)
    assert rig.popen.wait(120) == 0, rig.output()
    bag = tmp_path / "run" / "run.mcap"

    done = pam("report", bag, "--settle", SETTLE, "-o", tmp_path / "report.png")
    assert done.returncode == 0, done.stderr
    assert "errors on stamps: reference and contraction of the same sample" in done.stdout
    assert "warning" not in done.stderr, done.stderr
    reported = float(re.search(r"RMS error ([0-9.]+) mm", done.stdout).group(1)) * 1e-3
    truth, samples = ground_truth_rms(bag, SETTLE)
    assert samples > 0.5 * RUN * 9600 / 170, samples
    assert reported == pytest.approx(truth, rel=0.10), \
        f"report {reported * 1e3:.3f} mm, ground truth {truth * 1e3:.3f} mm"
