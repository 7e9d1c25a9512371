"""Split recordings as real processes: a bag directory over 9 s, read back and played, a kill
mid-bag, a full disk, and named topics that never appear."""
from __future__ import annotations

import re
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from conftest import PAM
from helpers import spin_until
from pam_bag.info import bag_info
from pam_bag.metadata import resolve_bag
from pam_bag.reading import BagStream

pytestmark = pytest.mark.integration

PUBLISHER = Path(__file__).resolve().parent.parent / "publisher.py"


def start_publisher(ros_process, topics, rate, kind="float64"):
    publisher = ros_process(argv=[sys.executable, PUBLISHER, *topics, "--rate", str(rate),
                                  "--kind", kind], name="publisher")
    assert publisher.wait_for_output("publishing", 30), publisher.output()
    return publisher


def published_count(publisher) -> int:
    found = re.search(r"stopped cleanly after (\d+) messages", publisher.log_path.read_text())
    return int(found.group(1))


def pam_bag_info(bag):
    return subprocess.run([str(PAM), "bag", "info", str(bag)], capture_output=True, text=True,
                          timeout=60)


def recorded(files, topic):
    """(counter value, log_time, file index) of ``topic`` over the bag's files, in order."""
    return [(deserialize_message(m.data, Float64).data, m.log_time, index)
            for index, path in enumerate(files) for m in BagStream(path, topics={topic})]


def sequences(files, topic):
    """The MCAP ``sequence`` field (publication sequence numbers) of ``topic``, in file order."""
    out = []
    for path in files:
        with open(path, "rb") as f:
            out += [m.sequence for _, _, m in make_reader(f).iter_messages(topics=[topic])]
    return out


def test_split_every_2_s_over_9_s_loses_nothing_and_info_and_play_take_the_bag(
        rclpy_node, ros_process, tmp_path):
    bag = tmp_path / "split"
    topics = [f"/bag_split/t{uuid.uuid4().hex[:6]}_{name}" for name in ("a", "b")]
    recorder = ros_process(argv=[PAM, "bag", "record", "-o", bag, "--max-bag-duration", "2",
                                 *topics], name="recorder")
    assert recorder.wait_for_output("recording to", 30), recorder.output()
    publisher = start_publisher(ros_process, topics, rate=100)
    for topic in topics:
        assert recorder.wait_for_output(f"subscribed to {topic}", 30), recorder.output()
    # Four splits: more than 8 s of messages; then the fifth file gets about a second.
    assert recorder.wait_for_output(f"now writing {bag / 'split_4.mcap'}", 60), recorder.output()
    seen: list[float] = []
    rclpy_node.create_subscription(Float64, topics[0], lambda m: seen.append(m.data),
                                   QoSProfile(depth=500))
    assert spin_until(rclpy_node, lambda: len(seen) >= 100, 30)
    assert publisher.stop() == 0
    count = published_count(publisher)
    spin_until(rclpy_node, lambda: seen and seen[-1] >= count - 1, 10)
    spin_until(rclpy_node, lambda: False, 1.0)  # the recorder's batch and its queue
    assert recorder.stop() == 0, recorder.output()

    files = resolve_bag(bag).files
    assert [p.name for p in files] == [f"split_{k}.mcap" for k in range(len(files))]
    assert len(files) >= 5
    for topic in topics:
        messages = recorded(files, topic)
        values = [v for v, _, _ in messages]
        first = int(values[0])
        # Every message from the first one the recorder matched to the last one sent, once each
        # (the last may be `count`: a tick the SIGINT cut between the publisher's two topics).
        assert values == [float(k) for k in range(first, first + len(values))]
        assert values[-1] >= count - 1, recorder.log_path.read_text()
        seq = sequences(files, topic)
        assert seq == list(range(seq[0], seq[0] + len(seq)))
        assert {index for _, _, index in messages} == set(range(len(files)))

    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["relative_file_paths"] == [p.name for p in files]
    total, previous_first, previous_last = 0, None, None
    for path, entry in zip(files, doc["files"]):
        with open(path, "rb") as f:
            stats = make_reader(f).get_summary().statistics  # each file complete on its own
        assert entry["message_count"] == stats.message_count
        assert entry["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
        # The split rule: a message more than 2 s after its file's first one starts the next file.
        times = [m.log_time for m in BagStream(path)]
        assert max(times) <= times[0] + 2_000_000_000
        if previous_first is not None:
            assert times[0] > previous_first + 2_000_000_000
            # split by log time: a file begins after the one before it ends (issue 22: ~40 ms
            # of overlap when each batch was written topic by topic)
            assert min(times) > previous_last, (path, min(times) - previous_last)
        assert times == sorted(times)
        previous_first, previous_last = times[0], max(times)
        total += stats.message_count
    assert doc["message_count"] == total
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in doc["topics_with_message_count"]}
    assert counts == {topic: len(recorded(files, topic)) for topic in topics}

    described = bag_info(bag)
    assert described.message_count == total and described.has_summary and described.duration > 8.0
    info = pam_bag_info(bag)
    assert info.returncode == 0 and info.stderr == ""
    assert f"Messages:          {total}" in info.stdout and "split_4.mcap" in info.stdout

    # Playback of the whole directory, then from 3 s in (inside the second file), one topic.
    expected = [v for v, _, _ in recorded(files, topics[0])]
    bag_start = next(iter(BagStream(files[0]))).log_time
    from_3_s = [v for v, t, _ in recorded(files, topics[0]) if t >= bag_start + 3_000_000_000]
    for extra, want in (([], expected), (["--start-offset", "3"], from_3_s)):
        got: list[float] = []
        sub = rclpy_node.create_subscription(Float64, topics[0],
                                             lambda m, got=got: got.append(m.data),
                                             QoSProfile(depth=2000))
        player = ros_process(argv=[PAM, "bag", "play", bag, "--rate", "4", "--topics", topics[0],
                                   *extra], name="player")
        spin_until(rclpy_node, lambda: not player.alive(), 60)
        spin_until(rclpy_node, lambda: len(got) >= len(want), 5)
        assert player.popen.wait(10) == 0, player.output()
        assert got == want, player.output()
        rclpy_node.destroy_subscription(sub)


def test_a_killed_split_recorder_leaves_a_readable_bag(rclpy_node, ros_process, tmp_path):
    bag = tmp_path / "killed"
    topic = f"/bag_split/t{uuid.uuid4().hex[:6]}_kill"
    recorder = ros_process(argv=[PAM, "bag", "record", "-o", bag, "-d", "1", topic],
                           name="recorder")
    assert recorder.wait_for_output("recording to", 30), recorder.output()
    start_publisher(ros_process, [topic], rate=100)
    assert recorder.wait_for_output(f"now writing {bag / 'killed_2.mcap'}", 60), recorder.output()
    seen: list[float] = []
    rclpy_node.create_subscription(Float64, topic, lambda m: seen.append(m.data),
                                   QoSProfile(depth=500))
    assert spin_until(rclpy_node, lambda: len(seen) >= 80, 30)  # past a flush period into the file
    recorder.signal(signal.SIGKILL)
    recorder.popen.wait(10)

    files = resolve_bag(bag).files
    names = [p.name for p in files]     # the kill may land after one more split: 3 files or more
    assert len(names) >= 3 and names == [f"killed_{i}.mcap" for i in range(len(names))], names
    values = [v for v, _, _ in recorded(files, topic)]
    assert values == [float(k) for k in range(int(values[0]), int(values[0]) + len(values))]
    described = bag_info(bag)
    assert [f.has_summary for f in described.files] == [True] * (len(names) - 1) + [False]
    assert described.files[-1].message_count > 0 and described.message_count == len(values)
    info = pam_bag_info(bag)
    assert info.returncode == 1 and "Traceback" not in info.stderr
    assert info.stderr.count("\n") == 1
    assert f"incomplete: {names[-1]}: file ends early" in info.stderr


def test_a_full_disk_stops_the_recorder_with_one_line_and_keeps_every_file(ros_process, tmp_path):
    mount_point = tmp_path / f"tiny-{uuid.uuid4().hex[:6]}"
    mount_point.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=192k", "tmpfs", str(mount_point)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root); tests/unit/test_bag_directory.py "
                    "simulates the full disk")
    try:
        bag = mount_point / "full"
        topics = [f"/bag_split/t{uuid.uuid4().hex[:6]}_{k}" for k in range(3)]
        err = tmp_path / "recorder.err"
        recorder = ros_process(argv=["bash", "-c", f"exec '{PAM}' bag record -o '{bag}' -d 1 "
                                     f"{' '.join(topics)} 2>'{err}'"], name="recorder")
        assert recorder.wait_for_output("recording to", 30), recorder.output()
        start_publisher(ros_process, topics, rate=500, kind="joint_state")
        assert recorder.popen.wait(120) == 1, recorder.output()
        lines = err.read_text().splitlines()
        assert len(lines) == 1 and "Traceback" not in err.read_text(), lines
        assert lines[0].startswith("pam bag record: error: ") and "disk full" in lines[0]
        assert f"readable with `pam bag info {bag}`" in lines[0]

        files = resolve_bag(bag).files
        assert len(files) >= 2
        for topic in topics:
            stamps = []
            for path in files:
                stamps += [deserialize_message(m.data, JointState).header.stamp.sec
                           for m in BagStream(path, topics={topic})]
            assert stamps and stamps == list(range(stamps[0], stamps[0] + len(stamps)))
        assert all(bag_info(p).has_summary for p in files[:-1])
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def test_named_topics_not_seen_are_reported_on_stderr_and_still_recorded_later(
        rclpy_node, ros_process, tmp_path):
    never, later = (f"/bag_split/t{uuid.uuid4().hex[:6]}_{name}" for name in ("never", "later"))
    path = tmp_path / "run.mcap"
    err = tmp_path / "recorder.err"
    recorder = ros_process(argv=["bash", "-c", f"exec '{PAM}' bag record -o '{path}' "
                                 f"{never} {later} 2>'{err}'"], name="recorder")
    assert recorder.wait_for_output("recording to", 30), recorder.output()
    spin_until(rclpy_node, lambda: err.exists() and err.read_text().count("\n") >= 2, 30)
    warnings = err.read_text().splitlines()
    assert len(warnings) == 2, warnings
    for topic, line in zip(sorted([never, later]), warnings):
        assert line.startswith(f"[recorder] warning: {topic}: no publisher seen after ")
        assert line.endswith("s; still recording, it is recorded if it appears")
    pub = rclpy_node.create_publisher(Float64, later, 10)
    assert recorder.wait_for_output(f"subscribed to {later}", 30), recorder.output()
    assert spin_until(rclpy_node, lambda: pub.get_subscription_count() >= 1, 30)
    for k in range(20):
        pub.publish(Float64(data=float(k)))
    spin_until(rclpy_node, lambda: False, 1.0)
    assert recorder.stop() == 0
    assert f"[recorder]   {never}: 0 (never seen)" in recorder.log_path.read_text()
    assert len(err.read_text().splitlines()) == 2  # warned once each
    got = [deserialize_message(m.data, Float64).data for m in BagStream(path)]
    assert got == [float(k) for k in range(20)]
