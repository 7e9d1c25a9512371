"""The bridge as a real process, with real WebSocket clients of both subprotocols.

``foxglove.websocket.v1``: @foxglove/ws-protocol's FoxgloveClient in node; ``foxglove.sdk.v1``:
Python's websockets speaking the protocol (tests/bridge_clients.py). Waits end on events,
with generous deadlines; nothing here measures time.
"""

from __future__ import annotations

import base64
import math
import sys
import time
from pathlib import Path

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bridge_clients import CLIENTS, SdkClient, free_port
from helpers import spin_until
from pam_ros.schema import message_definition

pytestmark = pytest.mark.integration

TESTS = Path(__file__).resolve().parents[1]
PAM = TESTS.parent / ".venv" / "bin" / "pam"
SUBPROTOCOLS = sorted(CLIENTS)


@pytest.fixture
def bridge(ros_process):
    """Start ``pam bridge`` on a free port: ``url, proc = bridge("--queue-depth", "4")``."""

    def start(*args):
        port = free_port()
        proc = ros_process(argv=[PAM, "bridge", "--port", str(port), *args], name="bridge")
        assert proc.wait_for_output("listening on ws://", 60), proc.output()
        return f"ws://127.0.0.1:{port}", proc

    return start


@pytest.fixture
def clients():
    """Open clients by subprotocol; all closed at the end of the test."""
    opened = []

    def open_client(subprotocol: str, url: str):
        client = CLIENTS[subprotocol](url)
        opened.append(client)
        return client

    yield open_client
    for client in opened:
        client.close()


def publisher(ros_process, *topics, rate=100.0, kind="float64"):
    proc = ros_process(
        argv=[
            sys.executable,
            str(TESTS / "publisher.py"),
            *topics,
            "--rate",
            str(rate),
            "--kind",
            kind,
        ],
        name=f"publisher-{kind}",
    )
    assert proc.wait_for_output("publishing", 30), proc.output()
    return proc


def spin_wait(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def bridge_subscribes(node, topic: str) -> bool:
    return any(
        info.node_name == "bridge_taker" for info in node.get_subscriptions_info_by_topic(topic)
    )


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_advertises_with_ros2msg_schemas_and_forwards_every_message(
    subprotocol, bridge, clients, ros_process
):
    publisher(ros_process, "/bt/float", rate=100.0)
    publisher(ros_process, "/bt/js", rate=50.0, kind="joint_state")
    url, proc = bridge()
    client = clients(subprotocol, url)
    opened = client.wait_for(lambda e: e["event"] in ("open", "rejected"))
    assert opened == {"event": "open", "protocol": subprotocol}
    info = client.wait_for(lambda e: e["event"] == "serverInfo")["info"]
    assert {"clientPublish", "parameters", "parametersSubscribe"} <= set(info["capabilities"])
    assert info["supportedEncodings"] == ["cdr"]

    for topic, type_name in (
        ("/bt/float", "std_msgs/msg/Float64"),
        ("/bt/js", "sensor_msgs/msg/JointState"),
    ):
        channel = client.wait_channel(topic, 30)
        assert (channel["encoding"], channel["schemaEncoding"], channel["schemaName"]) == (
            "cdr",
            "ros2msg",
            type_name,
        )
        assert channel["schema"] == message_definition(type_name)
    js_schema = client.channels["/bt/js"]["schema"]
    assert (
        "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in js_schema
    )  # dependencies as MCAP's ros2 profile

    float_sub = client.subscribe(client.channels["/bt/float"]["id"])
    js_sub = client.subscribe(client.channels["/bt/js"]["id"])
    floats = client.messages(float_sub, 150, timeout=60)
    states = client.messages(js_sub, 40, timeout=60)
    values = [deserialize_message(m["data"], Float64).data for m in floats]
    # every message, in order: the topic's whole rate reaches the client
    assert values == [values[0] + k for k in range(len(values))], values
    stamps = [deserialize_message(m["data"], JointState).header.stamp.sec for m in states]
    assert stamps == list(range(stamps[0], stamps[0] + len(stamps)))
    now = time.time_ns()
    assert all(
        abs(m["timestamp"] - now) < 60e9 for m in floats
    )  # receive times, ns since the epoch
    assert proc.alive()
    assert proc.stop() == 0   # SIGINT: a clean stop, and the client is told the server is going
    assert client.wait_for(lambda e: e["event"] == "close", 20)["code"] == 1001


def test_a_client_offering_neither_subprotocol_is_refused_and_the_app_gets_sdk_v1(bridge, clients):
    url, _ = bridge()
    refused = SdkClient(url, subprotocols=["foxglove.websocket.v2"])
    assert refused.wait_for(lambda e: e["event"] in ("open", "rejected")) == {
        "event": "rejected", "status": 400}
    both = SdkClient(
        url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]
    )  # as the app offers
    try:
        assert both.ws.subprotocol == "foxglove.sdk.v1"
    finally:
        both.close()


def test_subscribes_to_ros_only_while_a_client_is_and_survives_clients_that_vanish(
    bridge, clients, ros_process, rclpy_node
):
    publisher(ros_process, "/bt/float", rate=100.0)
    url, proc = bridge()
    node_client = clients("foxglove.websocket.v1", url)
    sdk_client = clients("foxglove.sdk.v1", url)
    channel = node_client.wait_channel("/bt/float", 30)["id"]
    sdk_client.wait_channel("/bt/float", 30)
    assert not bridge_subscribes(rclpy_node, "/bt/float")  # advertised, not subscribed

    a = node_client.subscribe(channel)
    b = sdk_client.subscribe(channel)
    node_client.messages(a, 20)
    sdk_client.messages(b, 20)
    assert spin_until(rclpy_node, lambda: bridge_subscribes(rclpy_node, "/bt/float"), 10)

    node_client.abort()  # mid-stream, no closing handshake
    after = [
        deserialize_message(m["data"], Float64).data
        for m in sdk_client.messages(b, 100, timeout=30)
    ]
    assert after == [after[0] + k for k in range(len(after))]  # the other client lost nothing
    assert proc.wait_for_output("disconnected: sent", 30), proc.output()  # its going noticed
    assert bridge_subscribes(rclpy_node, "/bt/float")

    sdk_client.abort()
    assert spin_until(
        rclpy_node, lambda: not bridge_subscribes(rclpy_node, "/bt/float"), 30
    ), "the bridge kept its ROS subscription after its last client vanished"
    again = clients("foxglove.sdk.v1", url)
    sub = again.subscribe(again.wait_channel("/bt/float", 30)["id"])
    assert len(again.messages(sub, 10)) == 10
    assert proc.alive()


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_client_publishing_reaches_ros_and_is_refused_where_not_allowed(
    subprotocol, bridge, clients, rclpy_node
):
    received: list[JointTrajectory] = []
    rclpy_node.create_subscription(
        JointTrajectory, "/tracker/joint_trajectory", received.append, 10
    )
    url, proc = bridge()
    client = clients(subprotocol, url)
    client.wait_for(lambda e: e["event"] == "serverInfo")
    channel = client.advertise("/tracker/joint_trajectory", "trajectory_msgs/msg/JointTrajectory")

    def pub_ready() -> bool:
        return any(i.node_name == "bridge_publish"
                   for i in rclpy_node.get_publishers_info_by_topic("/tracker/joint_trajectory"))

    assert spin_until(rclpy_node, pub_ready, 20), proc.output()
    time.sleep(1.0)  # let the new publisher and our subscriber match (DDS discovery)
    trajectory = JointTrajectory(
        joint_names=["muscle"], points=[JointTrajectoryPoint(positions=[0.02])]
    )
    trajectory.points[0].time_from_start.sec = 2
    client.publish(channel, serialize_message(trajectory))
    assert spin_until(rclpy_node, lambda: received, 20), client.statuses
    assert received[0].joint_names == ["muscle"] and list(received[0].points[0].positions) == [
        0.02
    ]
    assert received[0].points[0].time_from_start.sec == 2

    client.publish(channel, b"\x00\x01\x00\x00\xff")  # not a JointTrajectory
    assert (
        "not a CDR trajectory_msgs/msg/JointTrajectory"
        in client.wait_status("not a CDR")["message"]
    )
    client.advertise("/muscle/pressure_setpoint", "sensor_msgs/msg/FluidPressure")
    refused = client.wait_status("not allowed")
    assert (
        refused["level"] == 2 and "--allow-publish /muscle/pressure_setpoint" in refused["message"]
    )
    client.advertise("/tracker/joint_trajectory_x", "std_msgs/msg/Float64", encoding="json")
    client.wait_status("not allowed")
    spin_until(rclpy_node, lambda: False, 1.0)
    assert len(received) == 1 and proc.alive()


def test_allow_publish_adds_topics(bridge, clients, rclpy_node):
    received: list[float] = []
    rclpy_node.create_subscription(Float64, "/bt/command", lambda m: received.append(m.data), 10)
    url, _ = bridge("--allow-publish", "/bt/command")
    client = clients("foxglove.sdk.v1", url)
    channel = client.advertise("/bt/command", "std_msgs/Float64")
    assert spin_until(
        rclpy_node, lambda: rclpy_node.get_publishers_info_by_topic("/bt/command"), 20
    )
    time.sleep(1.0)
    client.publish(channel, serialize_message(Float64(data=4.25)))
    assert spin_until(rclpy_node, lambda: received, 20), client.statuses
    assert received == [4.25]


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_urdf_transforms_and_the_muscle_follow_the_joint_states(
    subprotocol, bridge, clients, ros_process, rclpy_node
):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    from pam_model import urdf
    from pam_model.params import load_params

    def decoder(channel):  # from the advertised schema alone, as a client does
        assert channel["encoding"] == channel["schemaEncoding"] == "protobuf"
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for file_proto in fds.file:
            pool.Add(file_proto)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))

    params = load_params()
    publisher(ros_process, "/joint_states", rate=50.0, kind="joint_state")  # elbow at 0.5 rad
    url, _ = bridge()
    client = clients(subprotocol, url)

    description = client.wait_channel("/robot_description", 30)
    assert description["schemaName"] == "std_msgs/msg/String"
    urdf_sub = client.subscribe(description["id"])
    urdf_text = deserialize_message(client.messages(urdf_sub, 1)[0]["data"], String).data
    assert urdf_text == urdf.robot_description(params)
    latched: list[String] = []  # a ROS subscriber arriving late gets it too: transient-local
    rclpy_node.create_subscription(
        String,
        "/robot_description",
        latched.append,
        QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    assert spin_until(rclpy_node, lambda: latched, 20) and latched[0].data == urdf_text

    transforms = client.wait_channel("/bridge/transforms", 30)
    assert transforms["schemaName"] == "foxglove.FrameTransforms"
    muscle = client.wait_channel("/bridge/muscle", 30)
    assert muscle["schemaName"] == "foxglove.SceneUpdate"
    tf_sub, scene_sub = client.subscribe(transforms["id"]), client.subscribe(muscle["id"])
    decoded = [
        decoder(transforms).FromString(m["data"]) for m in client.messages(tf_sub, 5, timeout=30)
    ]
    frames = {t.child_frame_id: t for t in decoded[-1].transforms}
    assert set(frames) == {"upper_arm", "forearm", "payload", "muscle_origin", "muscle_insertion"}
    elbow = frames["forearm"]
    assert elbow.parent_frame_id == "upper_arm"
    assert (elbow.rotation.y, elbow.rotation.w) == pytest.approx((math.sin(0.25), math.cos(0.25)))
    assert elbow.translation.z == pytest.approx(-params.geometry.b)
    seconds = [m.transforms[0].timestamp.seconds for m in decoded]
    assert seconds == sorted(seconds) and seconds[-1] > 0  # the samples' stamps (index s)

    scene = decoder(muscle).FromString(client.messages(scene_sub, 1, timeout=30)[0]["data"])
    line = scene.entities[0].lines[0]
    origin, insertion = urdf.muscle_anchors(params, 0.5)
    assert [(p.x, p.y, p.z) for p in line.points] == [
        pytest.approx(origin),
        pytest.approx(insertion),
    ]
    assert scene.entities[0].frame_id == "upper_arm"
    assert scene.entities[0].texts[0].text == "pressure unknown"

    setpoint = rclpy_node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
    deadline = time.monotonic() + 30
    text = ""
    while time.monotonic() < deadline and "bar" not in text:
        setpoint.publish(FluidPressure(fluid_pressure=3.0e5))
        event = client.messages(scene_sub, 1, timeout=30)[0]
        text = decoder(muscle).FromString(event["data"]).entities[0].texts[0].text
    assert text == "3.00 bar (setpoint)"


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_malformed_client_messages_get_a_status_error_and_the_bridge_stays_up(
    subprotocol, bridge, clients, ros_process
):
    publisher(ros_process, "/bt/float", rate=50.0)
    url, proc = bridge()
    client = clients(subprotocol, url)
    channel = client.wait_channel("/bt/float", 30)["id"]
    for send, expected in (
        (lambda: client.raw_text("{not json"), "not a JSON message"),
        (lambda: client.raw_text('{"op": "dance"}'), "unknown op 'dance'"),
        (
            lambda: client.raw_text('{"op": "subscribe", "subscriptions": [{"id": "x"}]}'),
            "unsigned 32-bit",
        ),
        (lambda: client.raw_binary(b"\x07\x00"), "unsupported binary opcode 0x07"),
        (lambda: client.raw_binary(b"\x01\x05\x00\x00\x00abc"), "not advertised"),
        (
            lambda: client.raw_text(
                '{"op":"subscribe","subscriptions":[{"id":77,"channelId":999999}]}'
            ),
            "no channel 999999",
        ),
    ):
        send()
        assert client.wait_status(expected)["level"] == 2
    sub = client.subscribe(channel)
    assert len(client.messages(sub, 20)) == 20
    assert proc.alive()


def _rate_windows(arrivals: list[float], start: float, end: float, window: float) -> list[int]:
    """Messages that arrived in each ``window`` s from ``start`` to ``end``."""
    counts = []
    t = start
    while t + window <= end:
        counts.append(sum(1 for a in arrivals if t <= a < t + window))
        t += window
    return counts


def test_big_requests_are_bounded_and_a_second_client_keeps_its_rate(
    bridge, clients, ros_process, rclpy_node
):
    """The sizes of issue 20: a 16.8 MB publish, 1M ids, 200 subscribe cycles over all channels."""
    rate = 100.0
    publisher(ros_process, "/bt/steady", rate=rate)
    publisher(ros_process, "/bt/a", "/bt/b", "/bt/c", "/bt/d", rate=20.0)
    received: list[JointTrajectory] = []
    rclpy_node.create_subscription(
        JointTrajectory, "/tracker/joint_trajectory", received.append, 10
    )
    url, proc = bridge()
    watcher = clients("foxglove.websocket.v1", url)     # the second client, at its rate
    steady = watcher.subscribe(watcher.wait_channel("/bt/steady", 30)["id"])
    watcher.messages(steady, 20, timeout=30)
    attacker = clients("foxglove.sdk.v1", url)
    for topic in ("/bt/a", "/bt/b", "/bt/c", "/bt/d"):
        attacker.wait_channel(topic, 30)
    channel = attacker.advertise("/tracker/joint_trajectory",
                                 "trajectory_msgs/msg/JointTrajectory")
    assert spin_until(rclpy_node, lambda: any(
        i.node_name == "bridge_publish"
        for i in rclpy_node.get_publishers_info_by_topic("/tracker/joint_trajectory")), 20)
    time.sleep(1.0)  # DDS matching of the bridge's publisher and ours
    # a trajectory just under the limit: decoded (off the loop) and published
    points = [JointTrajectoryPoint(positions=[0.01], velocities=[0.0]) for _ in range(18_000)]
    for k, point in enumerate(points):
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(k * 10, 1000)
        point.time_from_start.nanosec *= 1_000_000
    big_ok = serialize_message(JointTrajectory(joint_names=["elbow"], points=points))
    assert 900_000 < len(big_ok) < (1 << 20)

    start = time.monotonic()
    attacker.raw_binary(b"\x01" + channel.to_bytes(4, "little") + b"\x00" * 16_776_000)
    over = attacker.wait_status("over the limit", 60)
    assert over["level"] == 2 and "16776000 bytes" in over["message"]
    million = '{"op":"unadvertise","channelIds":[' + ",".join(
        str(i) for i in range(1_000_000, 2_000_000)) + "]}"
    assert len(million) > 7_900_000
    before = len(attacker.statuses)
    attacker.raw_text(million)
    attacker.wait_status("characters is over the limit", 60)
    many = '{"op":"unadvertise","channelIds":[' + ",".join(
        str(i) for i in range(5000, 5000 + 4096)) + "]}"
    attacker.raw_text(many)
    one = attacker.wait_status("no client channel 5000, 5001", 60)
    assert one["level"] == 1 and "and 4088 more" in one["message"]
    attacker.raw_binary(b"\x01" + channel.to_bytes(4, "little") + big_ok)
    ids = [c["id"] for c in attacker.channels.values()]
    for _ in range(200):
        attacker.unsubscribe_many(attacker.subscribe_many(ids))
    attacker.raw_text('{"op":"unadvertise","channelIds":[424242]}')   # a marker: all done
    attacker.wait_status("no client channel 424242", 120)
    end = time.monotonic()
    assert len(attacker.statuses) - before == 3, attacker.statuses[before:]  # one per request
    assert spin_until(rclpy_node, lambda: received, 20), attacker.statuses
    assert len(received[0].points) == 18_000

    # at least two whole 1 s windows from the first request on (a quiet host may be through
    # every request in under a second), and the watcher's arrivals until their end
    end = max(end, start + 2.0)
    time.sleep(max(0.0, end - time.monotonic()) + 0.5)
    arrivals = watcher.arrivals[steady]
    counts = _rate_windows(arrivals, start, end, 1.0)
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:]) if start <= a <= end]
    # the watcher's rate held while all that was done: no second without half its messages
    assert counts and min(counts) >= 0.5 * rate, (counts, max(gaps))
    assert max(gaps) < 0.5, (counts, max(gaps))
    assert proc.alive()


def test_tls_serves_wss(ros_process, clients):
    import ssl

    fixtures = TESTS / "fixtures"
    port = free_port()
    proc = ros_process(
        argv=[
            PAM,
            "bridge",
            "--port",
            str(port),
            "--tls-cert",
            fixtures / "tls_test_cert.pem",
            "--tls-key",
            fixtures / "tls_test_key.pem",
        ],
        name="bridge-tls",
    )
    assert proc.wait_for_output(f"listening on wss://127.0.0.1:{port}", 60), proc.output()
    context = ssl.create_default_context(cafile=str(fixtures / "tls_test_cert.pem"))
    client = SdkClient(f"wss://localhost:{port}", ssl=context)
    try:
        info = client.wait_for(lambda e: e["event"] == "serverInfo")["info"]
        assert "clientPublish" in info["capabilities"]
    finally:
        client.close()


def _handshake(subprotocol: str, url: str, headers: dict | None = None) -> dict:
    """Open a client and return its first event, "open" or "rejected" (then closed)."""
    client = CLIENTS[subprotocol](url, headers=headers)
    try:
        return client.wait_for(lambda e: e["event"] in ("open", "rejected"))
    finally:
        client.close()


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_with_a_token_file_only_clients_holding_the_token_get_in(subprotocol, bridge, tmp_path):
    token = "s3cret-Token_value"
    token_file = tmp_path / "token"
    token_file.write_text(token + "\n")
    token_file.chmod(0o600)
    url, proc = bridge("--token-file", token_file)
    assert f"clients must present the token of {token_file}" in proc.output()
    opened = {"event": "open", "protocol": subprotocol}
    refused = {"event": "rejected", "status": 401}
    assert _handshake(subprotocol, url) == refused                                  # missing
    assert _handshake(subprotocol, url + "/?token=wrong") == refused                # wrong
    assert _handshake(subprotocol, url + "/?token=" + token[:-1]) == refused        # a prefix
    assert _handshake(subprotocol, url, {"Authorization": "Bearer wrong"}) == refused
    assert _handshake(subprotocol, url + "/?token=" + token) == opened              # query
    assert _handshake(subprotocol, url, {"Authorization": f"Bearer {token}"}) == opened
    # a client let in is served as without a token
    client = CLIENTS[subprotocol](url + "/?token=" + token)
    try:
        info = client.wait_for(lambda e: e["event"] == "serverInfo")["info"]
        assert "clientPublish" in info["capabilities"]
    finally:
        client.close()
    assert spin_wait(lambda: proc.output().count("refused a client from 127.0.0.1:") >= 4, 10), \
        proc.output()
    assert token not in proc.output()    # never logged
    assert proc.alive()


def test_bound_beyond_localhost_without_a_token_file_it_generates_one(ros_process, clients):
    import re
    import stat

    port = free_port()
    proc = ros_process(argv=[PAM, "bridge", "--port", str(port), "--host", "0.0.0.0"],
                       name="bridge-open")
    assert proc.wait_for_output("layout:", 60), proc.output()
    text = proc.output()
    found = re.search(r"the token generated in (\S+) \(mode 0600", text)
    assert found, text
    token_file = Path(found.group(1))
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    token = token_file.read_text().strip()
    assert len(token) >= 40
    assert re.search(rf"ws://\S+:{port}/\?token={re.escape(token)};", text), text
    url = f"ws://127.0.0.1:{port}"
    for subprotocol in SUBPROTOCOLS:
        assert _handshake(subprotocol, url)["event"] == "rejected"
        assert _handshake(subprotocol, f"{url}/?token={token}")["event"] == "open"
    assert proc.stop() == 0
    assert not token_file.exists()      # the bridge made it, the bridge removes it


def test_a_bad_token_file_ends_with_one_clear_line(tmp_path):
    import subprocess

    for path, line in ((tmp_path / "none", "does not exist"), (tmp_path, "cannot be read")):
        done = subprocess.run([str(PAM), "bridge", "--port", "0", "--token-file", str(path)],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2 and f"token_file {str(path)!r} {line}" in done.stderr, \
            done.stderr
        assert "Traceback" not in done.stderr
    empty = tmp_path / "empty"
    empty.write_text("\n")
    done = subprocess.run([str(PAM), "bridge", "--port", "0", "--token-file", str(empty)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "holds no token" in done.stderr, done.stderr


def test_bad_options_end_with_one_clear_line(tmp_path):
    import socket
    import subprocess

    def run(*args):
        done = subprocess.run(
            [str(PAM), "bridge", *map(str, args)], capture_output=True, text=True, timeout=120
        )
        assert "Traceback" not in done.stderr, done.stderr
        return done.returncode, done.stderr

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        started = time.monotonic()
        done = subprocess.run([str(PAM), "bridge", "--port", str(port)], capture_output=True,
                              text=True, timeout=120)
        took = time.monotonic() - started
        # said plainly, first and alone (no "Open connection" hint), within a second (2 s
        # here for a loaded machine; ~0.3 s unloaded)
        assert done.returncode == 2 and done.stdout == "", (done.stdout, done.stderr)
        assert done.stderr.startswith(f"[bridge] error: port {port} is in use on 127.0.0.1"), \
            done.stderr
        assert len(done.stderr.splitlines()) == 1 and took < 2.0, (took, done.stderr)
        # the node itself (ros2 run, or a params file naming the port) says the same
        code, err = run("--ros-args", "-p", f"port:={port}")
        assert code == 2 and f"port {port} is in use on 127.0.0.1" in err, err
        assert "Open connection" not in err
    code, err = run("--port", 70000)
    assert code == 2 and "argument --port: port must be [0, 65535]; got 70000" in err, err
    code, err = run("--tls-cert", tmp_path / "c.pem")
    assert code == 2 and "both --tls-cert and --tls-key" in err
    code, err = run(
        "--port", 0, "--tls-cert", tmp_path / "none.pem", "--tls-key", tmp_path / "none.pem"
    )
    assert code == 2 and "cannot serve on 127.0.0.1:0" in err, err
    code, err = run("--queue-depth", 0)
    assert code == 2 and "argument --queue-depth: queue_depth must be [1, 100000]" in err, err
    # parameters after --ros-args: the node's own checks, one line naming the parameter
    for args, line in (
        (["-p", "topics:=/a"], "[bridge] parameter error: topics must be of type str_list"),
        (["-p", "transfrom_rate:=5.0"],
         "unknown parameter 'transfrom_rate' (did you mean 'transform_rate'?)"),
        (["-p", "transform_rate:=0.0"], "transform_rate must be [0.1, 500] Hz; got 0.0"),
        (["-p", 'allow_publish:=[""]'], "allow_publish must not hold empty names"),
    ):
        code, err = run("--port", 0, "--ros-args", *args)
        assert code == 2 and line in err and len(err.strip().splitlines()) == 1, err


def test_params_file_is_a_ros_parameter_file_and_the_model_set_is_its_own_option(
    bridge, clients, tmp_path
):
    import subprocess

    ros_file = tmp_path / "bridge.yaml"
    ros_file.write_text("/**/bridge:\n  ros__parameters:\n    transform_rate: 20.0\n"
                        "    frame_prefix: left/\n")
    url, proc = bridge("--params-file", ros_file, "--model-set", "thesis")
    client = clients("foxglove.sdk.v1", url)
    client.get_parameters(["/bridge.transform_rate", "/bridge.frame_prefix",
                           "/bridge.params_file"], "read")
    values = client.wait_for(lambda e: e["event"] == "parameterValues", 30)["values"]
    assert {p["name"]: p["value"] for p in values["parameters"]} == {
        "/bridge.transform_rate": 20.0, "/bridge.frame_prefix": "left/",
        "/bridge.params_file": "thesis"}
    for args, line in ((["--params-file", "thesis"], "params file 'thesis' does not exist"),
                       (["--model-set", "no_such_set"], "params_file 'no_such_set'")):
        done = subprocess.run([str(PAM), "bridge", "--port", "0", *args], capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 2 and line in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_unadvertises_a_topic_that_disappears(clients, ros_process):
    gone = publisher(ros_process, "/bt/gone", rate=20.0)
    port = free_port()  # started as `ros2 run pam_bridge bridge` would start it
    proc = ros_process("pam_bridge", "bridge", "--ros-args", "-p", f"port:={port}")
    assert proc.wait_for_output("listening on ws://", 60), proc.output()
    url = f"ws://127.0.0.1:{port}"
    client = clients("foxglove.websocket.v1", url)
    channel = client.wait_channel("/bt/gone", 30)["id"]
    sub = client.subscribe(channel)
    client.messages(sub, 5)
    gone.stop()
    event = client.wait_for(
        lambda e: e["event"] == "unadvertise" and channel in e["channelIds"], 30
    )
    assert channel in event["channelIds"] and "/bt/gone" not in client.channels


def test_a_topic_with_only_a_subscriber_is_offered_so_clients_know_its_type(
    bridge, clients, rclpy_node
):
    rclpy_node.create_subscription(
        JointTrajectory, "/tracker/joint_trajectory", lambda _m: None, 10
    )
    url, _ = bridge()
    client = clients("foxglove.websocket.v1", url)
    channel = client.wait_channel("/tracker/joint_trajectory", 30)
    assert channel["schemaName"] == "trajectory_msgs/msg/JointTrajectory"
    assert channel["schema"] == message_definition("trajectory_msgs/msg/JointTrajectory")


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_parameters_through_the_nodes_services(subprotocol, bridge, clients, ros_process):
    node = ros_process(argv=[sys.executable, str(TESTS / "param_node.py")], name="param-node")
    assert node.wait_for_output("ready", 30), node.output()
    url, _ = bridge()
    client = clients(subprotocol, url)
    client.wait_for(lambda e: e["event"] == "serverInfo")

    def values(request_id):
        event = client.wait_for(
            lambda e: e["event"] == "parameterValues" and e["values"].get("id") == request_id, 30
        )
        return {p["name"]: p for p in event["values"]["parameters"]}

    everything = {}
    deadline = time.monotonic() + 30
    while "/pam_test_params.gain" not in everything and time.monotonic() < deadline:  # discovery
        client.get_parameters([], "all")
        everything = values("all")
    assert everything["/pam_test_params.gain"] == {
        "name": "/pam_test_params.gain",
        "value": 1.5,
        "type": "float64",
    }
    assert everything["/pam_test_params.mode"]["value"] == "hold"
    assert not any(
        name.startswith("/bridge.") for name in everything
    )  # the bridge leaves itself out

    client.subscribe_parameter_updates(["/pam_test_params.gain"])
    time.sleep(0.5)
    client.set_parameters(
        [{"name": "/pam_test_params.gain", "value": 2}], "set-gain"
    )  # 2, not 2.0
    assert values("set-gain")["/pam_test_params.gain"] == {
        "name": "/pam_test_params.gain",
        "value": 2.0,
        "type": "float64",
    }
    # the update (no id) may come before or after the answer: look through what arrived
    assert spin_wait(
        lambda: any(
            e["event"] == "parameterValues" and "id" not in e["values"] for e in client.history
        ),
        30,
    )
    update = next(
        e for e in client.history if e["event"] == "parameterValues" and "id" not in e["values"]
    )
    assert update["values"]["parameters"] == [
        {"name": "/pam_test_params.gain", "value": 2.0, "type": "float64"}
    ]

    client.set_parameters([{"name": "/pam_test_params.port", "value": "/dev/ttyUSB0"}], "set-port")
    refused = client.wait_status("refused the set")
    assert refused["level"] == 2 and "/pam_test_params.port" in refused["message"]
    assert "read-only" in refused["message"]  # the node's own reason
    assert values("set-port")["/pam_test_params.port"]["value"] == "/dev/null"  # unchanged
    client.set_parameters([{"name": "/pam_test_params.no_such", "value": 1.0}], "set-undeclared")
    missing = client.wait_status("not found")   # an error, not silence
    assert missing["level"] == 2 and "no_such" in missing["message"]
    client.get_parameters(["/pam_test_params.mode", "/no_such_node.x"], "some")
    assert client.wait_status("/no_such_node did not answer")["level"] == 2
    assert values("some")["/pam_test_params.mode"]["value"] == "hold"


def test_a_slow_client_loses_its_oldest_messages_counted_on_diagnostics_the_others_nothing(
    bridge, clients, rclpy_node
):
    import json

    from diagnostic_msgs.msg import DiagnosticArray
    from websockets.sync.client import connect

    url, proc = bridge("--queue-depth", "4")
    big = rclpy_node.create_publisher(String, "/bt/big", 10)
    counter = rclpy_node.create_publisher(Float64, "/bt/count", 10)
    reports: list = []
    rclpy_node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: reports.extend(s for s in m.status if s.name == "bridge: clients"),
        10,
    )
    fast = clients("foxglove.sdk.v1", url)
    assert spin_until(rclpy_node, lambda: {"/bt/big", "/bt/count"} <= set(fast.channels), 30)
    # the slow client: reads its greeting, subscribes, then never reads again (websockets
    # stops taking from the socket once its small queue is full, so TCP pushes back)
    slow = connect(url, subprotocols=["foxglove.sdk.v1"], compression=None, max_queue=2)
    try:
        channels = {}
        while "/bt/big" not in channels:
            message = json.loads(slow.recv(timeout=30))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in message["channels"]})
        slow.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/bt/big"]}]}
            )
        )
        fast_sub = fast.subscribe(fast.channels["/bt/count"]["id"])
        payload = "x" * 200_000
        sent = [0]

        def tick():
            big.publish(String(data=payload))
            counter.publish(Float64(data=float(sent[0])))
            sent[0] += 1

        timer = rclpy_node.create_timer(0.02, tick)

        def dropped() -> bool:
            return any(
                s.level == b"\x01"
                and int({kv.key: kv.value for kv in s.values}["dropped_total"]) > 0
                for s in reports
            )

        # and enough sent for the check below: drops can show before 50 ticks on a busy host
        assert spin_until(rclpy_node, lambda: dropped() and sent[0] >= 60, 120), (
            proc.output()[-2000:], reports[-1:])
        rclpy_node.destroy_timer(timer)
        got = [
            deserialize_message(m["data"], Float64).data
            for m in fast.messages(fast_sub, 50, timeout=30)
        ]
        assert got == [got[0] + k for k in range(len(got))]  # the fast client lost nothing
        assert proc.alive()
    finally:
        slow.socket.close()


def test_demo_with_the_bridge_shows_the_arm_moving(ros_process, tmp_path):
    """`pam demo --bridge PORT`: sim, tracker, recorder, bridge; the 3D view's transforms move."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    port = free_port()
    demo = ros_process(
        argv=[PAM, "demo", "--bridge", str(port), "--duration", "20", "--out", tmp_path / "run"],
        name="demo",
    )
    assert demo.wait_for_output("watch live", 30), demo.output()
    deadline = time.monotonic() + 60
    client = None
    while client is None:
        try:
            client = SdkClient(f"ws://127.0.0.1:{port}")
        except OSError:
            assert time.monotonic() < deadline and demo.alive(), demo.output()
            time.sleep(0.5)
    try:
        client.wait_channel("/tracker/reference", 60)
        sub = client.subscribe(client.wait_channel("/bridge/transforms", 30)["id"])
        angles = set()
        deadline = time.monotonic() + 60   # the tracker's lead-in, then its sine moves the elbow
        while len(angles) <= 10 and time.monotonic() < deadline:
            event = client.messages(sub, 1, timeout=30)[0]
            forearm = next(t for t in FrameTransforms.FromString(event["data"]).transforms
                           if t.child_frame_id == "forearm")
            angles.add(round(2 * math.atan2(forearm.rotation.y, forearm.rotation.w), 4))
        assert len(angles) > 10, (angles, demo.output()[-2000:])
    finally:
        client.close()
    assert demo.popen.wait(90) == 0, demo.output()[-3000:]


def test_own_parameters_are_described_the_live_one_acts_and_read_only_ones_are_refused(
    bridge, clients, ros_process, rclpy_node
):
    """The bridge's settings through the standard services and its own parameters capability:
    ``transform_rate`` is live (the transforms thin out), the rest read-only, among them
    ``allow_publish``: no client can widen what clients may publish."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import DescribeParameters

    from pam_bridge.settings import BridgeSettings
    from pam_core.settings import spec_of

    publisher(ros_process, "/joint_states", rate=50.0, kind="joint_state")
    url, proc = bridge()
    describe = rclpy_node.create_client(DescribeParameters, "/bridge/describe_parameters")
    assert spin_until(rclpy_node, describe.service_is_ready, 30)
    future = describe.call_async(
        DescribeParameters.Request(names=["port", "allow_publish", "transform_rate"])
    )
    assert spin_until(rclpy_node, future.done, 30)
    port, allow, rate = future.result().descriptors
    assert port.read_only and allow.read_only and not rate.read_only
    assert rate.description == spec_of(BridgeSettings, "transform_rate").description
    assert "unit: Hz" in rate.additional_constraints
    assert port.integer_range[0].to_value == 65535

    client = clients("foxglove.sdk.v1", url)
    client.wait_for(lambda e: e["event"] == "serverInfo")
    client.set_parameters(
        [{"name": "/bridge.allow_publish", "value": ["/muscle/pressure_setpoint"]}], "widen"
    )
    refused = client.wait_status("refused the set", 30)
    assert "/bridge.allow_publish" in refused["message"] and "read-only" in refused["message"]
    client.advertise("/muscle/pressure_setpoint", "sensor_msgs/msg/FluidPressure")
    assert client.wait_status("not allowed")["level"] == 2  # still refused

    sub = client.subscribe(client.wait_channel("/bridge/transforms", 30)["id"])
    client.messages(sub, 3, timeout=30)
    client.set_parameters([{"name": "/bridge.transform_rate", "value": 0.5}], "slow")
    event = client.wait_for(
        lambda e: e["event"] == "parameterValues" and e["values"].get("id") == "slow", 30
    )
    assert event["values"]["parameters"][0]["value"] == 0.5
    reports: list = []
    rclpy_node.create_subscription(
        DiagnosticArray, "/diagnostics",
        lambda m: reports.extend(s for s in m.status if s.name == "bridge: clients"), 10)

    def changes() -> int:
        values = [{kv.key: kv.value for kv in s.values} for s in reports]
        return max((int(v["parameter_changes"]) for v in values), default=0)

    assert spin_until(rclpy_node, lambda: changes() == 1, 30), reports[-1:]
    # from now on at most one output per 2 s: two outputs on, a joint state received at
    # least 2 s later (less the time of one turn of the take thread; noise only adds)
    stamps = [m["timestamp"] for m in client.messages(sub, 6, timeout=120)][1:]
    gaps = [(b - a) * 1e-9 for a, b in zip(stamps, stamps[2:])]
    assert all(gap > 1.5 for gap in gaps), gaps
    assert proc.alive()


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_a_set_the_bridge_cannot_apply_or_of_an_undeclared_parameter_is_answered_with_why(
    subprotocol, bridge, clients
):
    """Issue 20: ``/bridge.transform_rate`` 1e-300 ended the bridge; a set of an undeclared
    parameter answered nothing."""
    url, proc = bridge()
    client = clients(subprotocol, url)
    client.wait_for(lambda e: e["event"] == "serverInfo")
    for value in (1e-300, 1e300, 0.0, -5.0):
        client.set_parameters([{"name": "/bridge.transform_rate", "value": value}], "tiny")
        refused = client.wait_status("refused the set", 30)
        # the reason names the bound: rclpy's range check (the declared range) or ours
        reason = refused["message"]
        assert refused["level"] == 2 and "transform_rate" in reason and (
            "Min: 0.1, Max: 500.0" in reason or "must be [0.1, 500] Hz" in reason), refused
        answer = client.wait_for(
            lambda e: e["event"] == "parameterValues" and e["values"].get("id") == "tiny", 30)
        assert answer["values"]["parameters"][0]["value"] == 50.0   # unchanged
    client.set_parameters([{"name": "/bridge.no_such_thing", "value": 1.0},
                           {"name": "/bridge.transform_rate", "value": 20.0}], "mixed")
    missing = client.wait_status("no such parameter", 30)
    assert missing["level"] == 2 and "/bridge.no_such_thing" in missing["message"]
    answer = client.wait_for(
        lambda e: e["event"] == "parameterValues" and e["values"].get("id") == "mixed", 30)
    assert answer["values"]["parameters"] == [
        {"name": "/bridge.transform_rate", "value": 20.0, "type": "float64"}]
    client.get_parameters(["/bridge.no_such_thing"], "get")
    assert "/bridge.no_such_thing: not found on /bridge, which has no such parameter" in \
        client.wait_status("no such parameter (not declared)", 30)["message"]
    assert proc.alive()
