"""The bridge's parts that need no graph: wire format, queues, parameter values, scene, layout."""

from __future__ import annotations

import base64
import json
import math
import os
import re
import struct
from pathlib import Path

import pytest
from rcl_interfaces.msg import ParameterType, ParameterValue

from pam_bridge import parameter_values as pv
from pam_bridge import auth, protocol, scene
from pam_bridge.cli import build_parser, ros_arguments, settings_values
from pam_bridge.feeds import Feed, Outbox
from pam_bringup.layout import layout_text, ready_trajectory
from pam_bridge.protocol import ProtocolError
from pam_bridge.settings import BridgeSettings

REPO = Path(__file__).resolve().parents[2]


# --- protocol --------------------------------------------------------------------------


def test_message_data_layout_is_the_specs():
    frame = protocol.message_data(7, 1_234_567_890_123, b"\x00\x01cdr")
    assert frame[0] == 0x01
    assert struct.unpack_from("<IQ", frame, 1) == (7, 1_234_567_890_123)
    assert frame[13:] == b"\x00\x01cdr"


def test_channels_send_text_schemas_as_text_and_binary_ones_base64():
    text = protocol.Channel(
        3, "/a", "cdr", "std_msgs/msg/Float64", b"float64 data", "ros2msg"
    ).to_json()
    assert text == {
        "id": 3,
        "topic": "/a",
        "encoding": "cdr",
        "schemaName": "std_msgs/msg/Float64",
        "schema": "float64 data",
        "schemaEncoding": "ros2msg",
    }
    binary = protocol.Channel(4, "/b", "protobuf", "foxglove.X", b"\xff\x00", "protobuf").to_json()
    assert base64.b64decode(binary["schema"]) == b"\xff\x00"
    message = json.loads(
        protocol.advertise([protocol.Channel(3, "/a", "cdr", "T", b"", "ros2msg")])
    )
    assert message["op"] == "advertise" and message["channels"][0]["id"] == 3


def test_client_messages_are_parsed():
    r = protocol.parse_text(
        '{"op":"subscribe","subscriptions":[{"id":0,"channelId":5},{"id":1,"channelId":6}]}'
    )
    assert (r.op, r.args["subscriptions"]) == ("subscribe", [(0, 5), (1, 6)])
    r = protocol.parse_text(
        '{"op":"advertise","channels":[{"id":1,"topic":"/t","encoding":"cdr",'
        '"schemaName":"trajectory_msgs/msg/JointTrajectory"}]}'
    )
    assert r.args["channels"][0].topic == "/t" and r.args["channels"][0].schema is None
    r = protocol.parse_text(
        '{"op":"setParameters","parameters":[{"name":"/n.p","value":2,"type":"float64"}],'
        '"id":"x"}'
    )
    assert r.args == {"parameters": [{"name": "/n.p", "value": 2, "type": "float64"}], "id": "x"}
    assert protocol.parse_text('{"op":"getParameters","parameterNames":[]}').args["id"] is None
    assert protocol.parse_binary(b"\x01" + struct.pack("<I", 9) + b"payload") == (9, b"payload")


@pytest.mark.parametrize(
    "text, reason",
    [
        ("not json", "not a JSON message"),
        ("[1, 2]", "must be a JSON object"),
        ('{"subscriptions": []}', "string field 'op'"),
        ('{"op": "dance"}', "unknown op 'dance'"),
        ('{"op": "subscribe"}', "missing field 'subscriptions'"),
        ('{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 1}]}', "unsigned 32-bit"),
        (
            '{"op": "subscribe", "subscriptions": [{"id": true, "channelId": 1}]}',
            "unsigned 32-bit",
        ),
        ('{"op": "subscribe", "subscriptions": [3]}', "dict items"),
        ('{"op": "unsubscribe", "subscriptionIds": ["a"]}', "unsigned 32-bit"),
        (
            '{"op": "advertise", "channels": [{"id": 1, "topic": "/t", "encoding": "cdr"}]}',
            "'schemaName'",
        ),
        ('{"op": "fetchAsset", "uri": "package://x", "requestId": 1}', "does not offer"),
    ],
)
def test_malformed_text_is_a_protocol_error_naming_the_problem(text, reason):
    with pytest.raises(ProtocolError, match=reason):
        protocol.parse_text(text)


@pytest.mark.parametrize(
    "data, reason",
    [
        (b"", "empty"),
        (b"\x02\x00\x00\x00\x00", "unsupported binary opcode 0x02"),
        (b"\x01\x00", "shorter"),
    ],
)
def test_malformed_binary_is_a_protocol_error(data, reason):
    with pytest.raises(ProtocolError, match=reason):
        protocol.parse_binary(data)


# --- outbox and feeds ---------------------------------------------------------------------


def test_outbox_drops_the_oldest_when_full_and_counts_it():
    wakes = []
    box = Outbox(3, lambda: wakes.append(1))
    for k in range(4):
        box.push(bytes([k]))
    box.push_many([b"\x04", b"\x05"])
    assert box.dropped == 3 and box.pushed == 6 and len(box) == 3
    assert box.take_all() == [b"\x03", b"\x04", b"\x05"] and box.take_all() == []
    assert len(wakes) == 1  # one wake-up for the burst: the consumer had not taken


def test_outbox_wakes_again_once_the_consumer_has_taken():
    wakes = []
    box = Outbox(10, lambda: wakes.append(1))
    box.push(b"a")
    assert box.take_all() == [b"a"]
    box.push_many([b"b", b"c"])
    box.push(b"d")
    assert len(wakes) == 2 and box.take_all() == [b"b", b"c", b"d"]


@pytest.mark.parametrize("size", [0, 1, 112, 113, 114, 1000, 65522, 65523, 200_000])
def test_message_frames_are_the_websocket_frames_of_message_data(size):
    from websockets.frames import Frame, Opcode

    payload = bytes(range(256)) * (size // 256) + bytes(size % 256)
    expected = Frame(Opcode.BINARY, protocol.message_data(7, 1_234_567_890_123, payload))
    assert protocol.message_frame(7, 1_234_567_890_123, payload) == expected.serialize(
        mask=False, extensions=[]
    )


def test_feeds_stage_their_batches_and_each_outbox_is_flushed_once():
    wakes = []
    box = Outbox(10, lambda: wakes.append(1))
    a, b = Feed("/a", "std_msgs/msg/Float64"), Feed("/b", "std_msgs/msg/Float64")
    a.add_target(box, 1)
    b.add_target(box, 2)
    staged: list = []
    a.deliver_batch([(1, b"a1"), (2, b"a2")], staged)
    b.deliver_batch([(3, b"b1")], staged)
    assert staged == [box] and len(box) == 0 and not wakes  # nothing pushed before the flush
    for outbox in staged:
        outbox.flush()
    assert len(wakes) == 1 and box.take_all() == [
        protocol.message_frame(1, 1, b"a1"),
        protocol.message_frame(1, 2, b"a2"),
        protocol.message_frame(2, 3, b"b1"),
    ]


def test_feed_fans_out_framed_batches_taps_the_newest_and_replays_latched_ones():
    feed = Feed("/robot_description", "std_msgs/msg/String", transient_local=True)
    tapped = []
    feed.add_tap(lambda t, p: tapped.append((t, p)))
    early = Outbox(10, lambda: None)
    feed.add_target(early, 4)
    feed.deliver_batch([(100, b"urdf"), (101, b"urdf2")])
    assert tapped == [(101, b"urdf2")]  # a tap keeps the latest: the batch's newest only
    late = Outbox(10, lambda: None)
    feed.add_target(late, 9)  # subscribes after the message: gets the latched copy
    assert early.take_all() == [protocol.message_frame(4, 100, b"urdf"),
                                protocol.message_frame(4, 101, b"urdf2")]
    assert late.take_all() == [protocol.message_frame(9, 101, b"urdf2")]
    feed.remove_outbox(early)
    feed.deliver(200, b"x")
    assert early.take_all() == [] and late.take_all() == [protocol.message_frame(9, 200, b"x")]
    assert feed.delivered == 3 and feed.wanted
    feed.remove_outbox(late, 9)
    feed.remove_tap(feed.taps[0])
    assert not feed.wanted


# --- parameters --------------------------------------------------------------------------


def _value(kind, **fields) -> ParameterValue:
    return ParameterValue(type=kind, **fields)


@pytest.mark.parametrize(
    "value, expected",
    [
        (_value(ParameterType.PARAMETER_BOOL, bool_value=True), {"value": True}),
        (_value(ParameterType.PARAMETER_INTEGER, integer_value=5), {"value": 5}),
        (
            _value(ParameterType.PARAMETER_DOUBLE, double_value=2.0),
            {"value": 2.0, "type": "float64"},
        ),
        (_value(ParameterType.PARAMETER_STRING, string_value="sine"), {"value": "sine"}),
        (
            _value(ParameterType.PARAMETER_BYTE_ARRAY, byte_array_value=[b"A", b"B"]),
            {"value": "QUI=", "type": "byte_array"},
        ),
        (
            _value(ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[1.0, 2.5]),
            {"value": [1.0, 2.5], "type": "float64_array"},
        ),
        (_value(ParameterType.PARAMETER_STRING_ARRAY, string_array_value=["a"]), {"value": ["a"]}),
        (_value(ParameterType.PARAMETER_NOT_SET), {}),
    ],
)
def test_parameter_values_go_out_as_foxglove_bridge_sends_them_and_come_back(value, expected):
    entry = pv.to_ws("/tracker.x", value)
    assert entry == {"name": "/tracker.x", **expected}
    back = pv.from_ws(json.loads(json.dumps(entry)))
    assert back.type == value.type
    assert pv.to_ws("/tracker.x", back) == entry


def test_a_whole_number_for_a_double_parameter_stays_a_double():
    assert pv.from_ws({"name": "/n.p", "value": 2}).type == ParameterType.PARAMETER_INTEGER
    assert (
        pv.from_ws({"name": "/n.p", "value": 2}, ParameterType.PARAMETER_DOUBLE).double_value
        == 2.0
    )
    assert (
        pv.from_ws({"name": "/n.p", "value": [1, 2]}, ParameterType.PARAMETER_DOUBLE_ARRAY).type
        == ParameterType.PARAMETER_DOUBLE_ARRAY
    )


@pytest.mark.parametrize(
    "entry, reason",
    [
        ({"name": "/n.p", "value": {"a": 1}}, "cannot hold dict"),
        ({"name": "/n.p", "value": [1, "a"]}, "one type"),
        ({"name": "/n.p", "value": "!!", "type": "byte_array"}, "base64"),
        ({"name": "/n.p", "value": 1, "type": "int128"}, "type hint"),
    ],
)
def test_impossible_parameter_values_are_refused(entry, reason):
    with pytest.raises(ProtocolError, match=reason):
        pv.from_ws(entry)


def test_parameter_names_are_node_dot_parameter():
    assert pv.split_name("/left/tracker.qos_overrides./x.depth") == (
        "/left/tracker",
        "qos_overrides./x.depth",
    )
    for bad in ("tracker.x", "/tracker", "/.x", "/tracker."):
        with pytest.raises(ProtocolError):
            pv.split_name(bad)


# --- settings and CLI ---------------------------------------------------------------------


def test_settings_are_one_declaration_with_lists_ranges_and_rules():
    from pam_core.settings import SettingError, build, specs

    s = build(BridgeSettings, {"topics": ["/joint_states", "/tracker/*"], "port": 0})
    assert s.topics == ("/joint_states", "/tracker/*") and s.port == 0
    assert s.allow_publish == ("tracker/joint_trajectory",) and s.host == "127.0.0.1"
    assert build(BridgeSettings, {}).topics == ("/*",)
    assert all(spec.description.endswith(".") for spec in specs(BridgeSettings))
    assert [spec.name for spec in specs(BridgeSettings) if spec.live] == ["transform_rate"]
    for change, reason in (
        ({"port": 70000}, "port must be [0, 65535]"),
        ({"queue_depth": 0}, "queue_depth must be [1, 100000]"),
        ({"transform_rate": 0.0}, "transform_rate must be [0.1, 500] Hz"),
        ({"transform_rate": 1e-300}, "transform_rate must be [0.1, 500] Hz"),
        ({"topics": "/a /b"}, "topics must be a list"),
        ({"allow_publish": [""]}, "allow_publish must not hold empty names"),
        ({"host": " "}, "host must name an address"),
        ({"tls_certfile": "c.pem"}, "TLS needs both tls_certfile and tls_keyfile"),
    ):
        with pytest.raises(SettingError, match=re.escape(reason)):
            build(BridgeSettings, change)


def test_cli_options_are_the_settings_and_become_ros_parameters():
    from pam_core.settings import spec_of

    parser = build_parser()
    values = settings_values(
        parser.parse_args(["--port", "9000", "--topics", "/a", "/b/*", "--allow-publish", "/x"])
    )
    assert values == {"port": 9000, "topics": ("/a", "/b/*"),
                      "allow_publish": ("tracker/joint_trajectory", "/x")}
    ros = ros_arguments(values)
    assert ros[0] == "--ros-args"
    pairs = dict(ros[i + 1].split(":=", 1) for i in range(1, len(ros), 2))
    assert pairs["port"] == "9000" and json.loads(pairs["topics"]) == ["/a", "/b/*"]
    assert json.loads(pairs["allow_publish"]) == ["tracker/joint_trajectory", "/x"]
    assert settings_values(parser.parse_args([])) == {}  # defaults stay the node's
    helps = {a.dest: a.help for a in parser._actions}
    assert spec_of(BridgeSettings, "queue_depth").description.rstrip(".") in helps["queue_depth"]
    assert "Default 256." in helps["queue_depth"] and "[1, 100000]" in helps["queue_depth"]
    assert "(with --tls-key)" in helps["tls_certfile"]


# --- scene ---------------------------------------------------------------------------------


def _decoder(message_class):
    """A message class built only from the advertised FileDescriptorSet, as a client does."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(scene.descriptor_set(message_class))
    pool = descriptor_pool.DescriptorPool()
    for file_proto in fds.file:
        pool.Add(file_proto)
    return message_factory.GetMessageClass(
        pool.FindMessageTypeByName(message_class.DESCRIPTOR.full_name)
    )


def test_frame_transforms_decode_from_the_advertised_schema_alone():
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from pam_model import urdf
    from pam_model.params import load_params

    transforms = urdf.joint_transforms(urdf.joints(load_params()), {"elbow": 1.0})
    decoded = _decoder(FrameTransforms).FromString(
        scene.frame_transforms(transforms, 5_000_000_123)
    )
    elbow = next(t for t in decoded.transforms if t.child_frame_id == "forearm")
    assert (elbow.timestamp.seconds, elbow.timestamp.nanos) == (5, 123)
    assert (elbow.rotation.y, elbow.rotation.w) == pytest.approx((math.sin(0.5), math.cos(0.5)))
    assert len(decoded.transforms) == len(transforms)


def test_muscle_scene_and_its_colour_scale():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    assert scene.pressure_colour(0.0, 6e5)[:3] == scene.RELAXED_RGB
    assert scene.pressure_colour(9e5, 6e5)[:3] == pytest.approx(scene.INFLATED_RGB)  # clamped
    assert scene.pressure_colour(None, 6e5)[:3] == scene.UNKNOWN_RGB
    data = scene.muscle_scene((0, 0, 0), (0.05, 0, -0.3), 3e5, 6e5, "upper_arm", 10, "measured")
    decoded = _decoder(SceneUpdate).FromString(data)
    entity = decoded.entities[0]
    assert entity.frame_id == "upper_arm" and entity.id == "muscle"
    line = entity.lines[0]
    assert [(p.x, p.z) for p in line.points] == [(0, 0), pytest.approx((0.05, -0.3))]
    assert line.color.r == pytest.approx(0.5 * (scene.RELAXED_RGB[0] + scene.INFLATED_RGB[0]))
    assert entity.texts[0].text == "3.00 bar (measured)"


# --- layout --------------------------------------------------------------------------------


def test_the_shipped_layout_is_the_generators_output():
    shipped = REPO / "pam_ws" / "src" / "pam_bringup" / "foxglove" / "pam_rig_layout.json"
    assert (
        shipped.read_text() == layout_text()
    ), "regenerate: python -m pam_bringup.layout > pam_ws/src/pam_bringup/foxglove/..."
    config = json.loads(shipped.read_text())["configById"]
    assert {k.split("!")[0] for k in config} >= {
        "3D",
        "Plot",
        "DiagnosticSummary",
        "Publish",
        "Parameters",
    }
    plotted = {p["value"] for k, c in config.items() if k.startswith("Plot!") for p in c["paths"]}
    assert {
        "/tracker/reference.data",
        "/muscle/contraction.data",
        "/muscle/pressure_setpoint.fluid_pressure",
        "/tracker/feedforward.fluid_pressure",
        "/tracker/feedback.fluid_pressure",
        "/muscle/pressure.fluid_pressure",
    } <= plotted
    urdf_layer = config["3D!arm"]["layers"]["pam-urdf"]
    assert (urdf_layer["sourceType"], urdf_layer["topic"]) == ("topic", "/robot_description")


def test_the_ready_trajectory_is_a_joint_trajectory_within_the_muscles_reach():
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from pam_model import statics
    from pam_model.params import load_params

    data = json.loads(json.loads(layout_text())["configById"]["Publish!trajectory"]["value"])
    assert data == ready_trajectory()
    msg = JointTrajectory(
        joint_names=data["joint_names"],
        points=[
            JointTrajectoryPoint(
                positions=p["positions"], time_from_start=Duration(**p["time_from_start"])
            )
            for p in data["points"]
        ],
    )
    assert msg.joint_names == ["muscle"] and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
        0,
        0,
    )
    times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]
    assert all(b > a for a, b in zip(times, times[1:])) and times[0] > 0
    reach = statics.reachable_range(load_params())
    assert all(reach.contraction_min < p.positions[0] < reach.contraction_max for p in msg.points)


# --- token authentication -----------------------------------------------------------------


def test_a_token_is_accepted_from_the_query_or_a_bearer_header_and_nothing_else():
    token = "abc-DEF_123"
    assert auth.accepts(token, f"/?token={token}", None)
    assert auth.accepts(token, f"/?x=1&token={token}", None)
    assert auth.accepts(token, "/", f"Bearer {token}")
    assert auth.accepts(token, "/", f"bearer  {token} ")
    assert auth.accepts(token, "/?token=wrong", f"Bearer {token}")  # one of them holds it
    for path, header in (("/", None), ("/?token=", None), ("/?token=abc-DEF_12", None),
                         (f"/?token={token}x", None), ("/", token), ("/", f"Basic {token}"),
                         (f"/{token}", None), (f"/?tok={token}", None)):
        assert not auth.accepts(token, path, header), (path, header)


def test_loopback_hosts_are_told_from_the_others():
    for host in ("127.0.0.1", "127.1.2.3", "::1", "localhost"):
        assert auth.is_loopback(host), host
    for host in ("0.0.0.0", "::", "192.168.1.5", "rig-host", "localhost.example.com"):
        assert not auth.is_loopback(host), host


def test_a_generated_token_file_is_the_owners_only_and_holds_a_long_random_token(tmp_path):
    import stat

    path, token = auth.generate_token_file(str(tmp_path))
    again, other = auth.generate_token_file(str(tmp_path))
    assert path != again and token != other and len(token) >= 40
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600 and not auth.others_may_read(path)
    assert auth.read_token(path) == token
    assert auth.url_with_token("ws", "rig", 8765, token) == f"ws://rig:8765/?token={token}"
    assert auth.url_with_token("wss", "::1", 1, "t") == "wss://[::1]:1/?token=t"


def test_a_token_file_that_cannot_serve_is_refused_naming_it(tmp_path):
    empty = tmp_path / "empty"
    empty.write_text("\n")
    for path, text in ((tmp_path / "none", "does not exist"), (tmp_path, "cannot be read"),
                       (empty, "holds no token")):
        with pytest.raises(auth.TokenError, match=text):
            auth.read_token(str(path))


# --- limits of one client message ---------------------------------------------------------


def test_a_text_message_over_the_limit_is_refused_before_it_is_parsed():
    text = '{"op":"unadvertise","channelIds":[' + "1," * (protocol.MAX_TEXT_CHARS // 2) + "1]}"
    with pytest.raises(ProtocolError, match="characters is over the limit of 1048576"):
        protocol.parse_text(text)
    with pytest.raises(ProtocolError, match="not read"):
        protocol.parse_text("[" * (protocol.MAX_TEXT_CHARS + 1))


@pytest.mark.parametrize("op, field, item", [
    ("unadvertise", "channelIds", "1"), ("unsubscribe", "subscriptionIds", "1"),
    ("subscribe", "subscriptions", '{"id":1,"channelId":1}'),
    ("getParameters", "parameterNames", '"/a.b"'),
])
def test_a_request_with_more_entries_than_the_limit_is_refused_whole(op, field, item):
    at_limit = f'{{"op":"{op}","{field}":[' + ",".join([item] * protocol.MAX_ITEMS) + "]}"
    assert protocol.parse_text(at_limit).op == op
    over = f'{{"op":"{op}","{field}":[' + ",".join([item] * (protocol.MAX_ITEMS + 1)) + "]}"
    with pytest.raises(ProtocolError, match=f"{op}: 4097 entries in '{field}', more than the 4096"):
        protocol.parse_text(over)


def test_client_message_data_over_the_limit_is_refused_naming_its_size():
    header = b"\x01" + (7).to_bytes(4, "little")
    assert protocol.parse_binary(header + b"x" * protocol.MAX_PUBLISH_BYTES)[0] == 7
    with pytest.raises(ProtocolError, match="of 1048577 bytes for client channel 7 is over"):
        protocol.parse_binary(header + b"x" * (protocol.MAX_PUBLISH_BYTES + 1))


def test_the_arm_views_period_refuses_rates_that_give_no_period():
    from pam_bridge.arm import period_ns

    assert period_ns(50.0) == 20_000_000 and period_ns(0.1) == 10_000_000_000
    for rate in (1e-300, 0.0, -1.0, math.inf, math.nan, 1e10):
        with pytest.raises(ValueError, match="transform_rate must be a positive rate"):
            period_ns(rate)
