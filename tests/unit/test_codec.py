"""pam_core.driver.codec: frame and command encoding/decoding, resynchronisation, counters."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pam_core.driver import codec
from pam_core.driver.codec import (TAP_COMMAND_LENGTH, Command, Frame, FrameParser, CommandParser, ProtocolError,
                              decode_frame, encode_frame, encode_tap_command, encode_vent, line_frame_rate,
                              link_latency, parse_command)
from pam_model.sensor import MAX_MILLIVOLTS, millivolts_for_adc


# --- encoder ---------------------------------------------------------------------

def test_encode_frame_matches_the_contract_layout():
    assert encode_frame(1234, tap=109, counter=7) == b"A1234N109M007H789"
    assert encode_frame(0, tap=0, counter=0) == b"A0000N000M000H789"
    assert encode_frame(4995, tap=255, counter=999) == b"A4995N255M999H789"


def test_encode_frame_v1_sends_the_seed_trailer_whatever_the_state():
    assert encode_frame(2500, protocol="v1") == b"A2500N123M456H789"
    assert encode_frame(2500, tap=40, counter=3, protocol="v1") == b"A2500N123M456H789"


def test_encode_frame_wraps_the_counter_modulo_1000():
    assert encode_frame(5, tap=1, counter=1234) == b"A0005N001M234H789"


@pytest.mark.parametrize("kwargs, match", [
    (dict(millivolts=4996, tap=0, counter=0), "millivolts 4996"),
    (dict(millivolts=-1, tap=0, counter=0), "millivolts -1"),
    (dict(millivolts=12.5, tap=0, counter=0), "must be an int"),
    (dict(millivolts=100, tap=256, counter=0), "tap 256"),
    (dict(millivolts=100, tap=-1, counter=0), "tap -1"),
    (dict(millivolts=100, tap=3, counter=-1), "counter"),
    (dict(millivolts=100), "pass both"),
    (dict(millivolts=100, tap=3), "pass both"),
    (dict(millivolts=100, tap=3, counter=1, protocol="v3"), "unknown protocol"),
])
def test_encode_frame_rejects_values_outside_their_fields(kwargs, match):
    with pytest.raises(ProtocolError, match=match):
        encode_frame(**kwargs)


def test_every_adc_count_round_trips_through_a_frame():
    for adc in range(1024):
        mv = millivolts_for_adc(adc)
        frame = decode_frame(encode_frame(mv, tap=adc % 256, counter=adc))
        assert frame == Frame(mv, adc % 256, adc % 1000)
    assert millivolts_for_adc(1023) == MAX_MILLIVOLTS == 4995


# --- single-frame decoder -----------------------------------------------------------

def test_decode_frame_v1_ignores_the_trailer_digits():
    assert decode_frame(b"A2500N123M456H789", "v1") == Frame(2500)
    assert decode_frame(b"A2500N999M999H789", "v1") == Frame(2500)


@pytest.mark.parametrize("data, match", [
    (b"A5000N000M000H789", "millivolts 5000"),
    (b"A9999N123M456H789", "millivolts 9999"),
    (b"A1000N256M000H789", "tap 256"),
    (b"A1000N000M000H788", "malformed"),
    (b"A10a0N000M000H789", "malformed"),
    (b"B1000N000M000H789", "malformed"),
    (b"A1000X000M000H789", "malformed"),
    (b"A 100N000M000H789", "malformed"),
    (b"A1000N000M000H78", "17 bytes"),
    (b"A1000N000M000H7899", "17 bytes"),
])
def test_decode_frame_rejects_bad_fields_with_the_reason(data, match):
    with pytest.raises(ProtocolError, match=match):
        decode_frame(data)


def test_v1_accepts_a_tap_field_above_255_because_it_is_not_a_tap():
    assert decode_frame(b"A1000N999M000H789", "v1") == Frame(1000)
    with pytest.raises(ProtocolError):
        decode_frame(b"A5000N123M456H789", "v1")


# --- streaming parser -----------------------------------------------------------------

def test_parser_keeps_a_partial_frame_across_reads():
    parser = FrameParser()
    data = encode_frame(1000, 10, 1) + encode_frame(2000, 20, 2)
    out = []
    for i in range(len(data)):
        out += parser.feed(data[i:i + 1])
    assert out == [Frame(1000, 10, 1), Frame(2000, 20, 2)]
    assert parser.counters.good == 2 and parser.counters.bad == 0


def test_parser_resynchronises_after_a_truncated_frame():
    parser = FrameParser()
    frames = parser.feed(b"A12" + encode_frame(3000, 5, 9) + b"A1234N1" + encode_frame(10, 6, 10))
    assert frames == [Frame(3000, 5, 9), Frame(10, 6, 10)]
    assert parser.counters.bad == 2
    assert parser.counters.skipped_bytes == 3 + 7


def test_parser_skips_noise_between_frames():
    parser = FrameParser()
    frames = parser.feed(b"\x00\xffnoise\r\n" + encode_frame(42, 0, 0) + b"zz")
    assert frames == [Frame(42, 0, 0)]
    assert parser.counters.bad == 0
    assert parser.counters.skipped_bytes == 9 + 2


def test_parser_counts_lost_frames_from_counter_gaps_including_wraparound():
    parser = FrameParser()
    parser.feed(encode_frame(1, 0, 997) + encode_frame(1, 0, 998) + encode_frame(1, 0, 2))
    assert parser.counters.lost == 3  # 999, 0, 1
    parser.feed(encode_frame(1, 0, 2))  # repeated count: a firmware restart, nothing known lost
    assert parser.counters.lost == 3


def test_parser_reset_forgets_the_sequence_but_keeps_the_totals():
    parser = FrameParser()
    parser.feed(encode_frame(1, 0, 10) + b"A12")
    parser.reset()
    assert parser.feed(encode_frame(1, 0, 500)) == [Frame(1, 0, 500)]
    assert parser.counters.lost == 0 and parser.counters.good == 2


def test_parser_v1_yields_no_tap_or_counter_and_no_lost_frames():
    parser = FrameParser("v1")
    frames = parser.feed(encode_frame(100, protocol="v1") * 3)
    assert frames == [Frame(100)] * 3
    assert parser.counters.lost == 0


def test_parser_rejects_unknown_protocol():
    with pytest.raises(ProtocolError, match="unknown protocol"):
        FrameParser("v9")


# --- property tests: nothing that was not sent ever comes out ------------------------

samples = st.tuples(st.integers(0, MAX_MILLIVOLTS), st.integers(0, 255), st.integers(0, 999))
# noise that can neither start a frame ('A') nor complete a truncated one (every
# frame ends in a digit), so the frames that come out must be exactly the whole ones sent
noise = st.binary(max_size=40).map(lambda b: bytes(c for c in b if c != ord("A") and not 48 <= c <= 57))
piece = st.one_of(
    samples.map(lambda s: ("frame", s)),
    st.tuples(samples, st.integers(1, 16)).map(lambda t: ("truncated", t)),
    noise.map(lambda n: ("noise", n)),
)


def _render(pieces, protocol):
    data, sent = b"", []
    for kind, value in pieces:
        if kind == "frame":
            data += encode_frame(*value, protocol=protocol)
            sent.append(value)
        elif kind == "truncated":
            (mv, tap, counter), length = value
            data += encode_frame(mv, tap, counter, protocol=protocol)[:length]
        else:
            data += value
    return data, sent


@settings(max_examples=300, deadline=None)
@given(st.lists(piece, max_size=30), st.lists(st.integers(1, 40), min_size=1, max_size=10),
       st.sampled_from(["v1", "v2"]))
def test_spliced_and_truncated_streams_yield_exactly_the_whole_frames(pieces, chunk_sizes, protocol):
    data, sent = _render(pieces, protocol)
    parser = FrameParser(protocol)
    out, pos, i = [], 0, 0
    while pos < len(data):  # the port returns arbitrary chunk sizes
        size = chunk_sizes[i % len(chunk_sizes)]
        out += parser.feed(data[pos:pos + size])
        pos += size
        i += 1
    if protocol == "v2":
        assert out == [Frame(*s) for s in sent]
    else:
        assert out == [Frame(s[0]) for s in sent]
    assert parser.counters.good == len(sent)
    truncated = sum(1 for kind, _ in pieces if kind == "truncated")
    # every truncated frame is rejected once its 17-byte window is complete, or is still pending
    assert truncated - 1 <= parser.counters.bad <= truncated


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.sampled_from(["v1", "v2"]))
def test_random_bytes_never_crash_and_only_yield_valid_values(data, protocol):
    parser = FrameParser(protocol)
    out = parser.feed(data[:len(data) // 2]) + parser.feed(data[len(data) // 2:])
    for frame in out:
        assert 0 <= frame.millivolts <= MAX_MILLIVOLTS
        # a frame that came out is literally in the stream
        assert encode_frame(frame.millivolts, frame.tap, frame.counter, protocol) in data or protocol == "v1"
    assert parser.counters.good == len(out)
    # the only bytes unaccounted for are a pending partial frame
    consumed = parser.counters.skipped_bytes + 17 * parser.counters.good
    assert len(data) - 16 <= consumed <= len(data)


@settings(max_examples=200, deadline=None)
@given(st.lists(samples, min_size=1, max_size=20), st.binary(min_size=1, max_size=20))
def test_noise_injected_anywhere_never_invents_a_value(samples_, noise_bytes):
    data = b"".join(encode_frame(*s) for s in samples_)
    cut = len(noise_bytes) * 7 % len(data)
    corrupted = data[:cut] + noise_bytes + data[cut:]
    sent = {Frame(*s) for s in samples_}
    out = FrameParser().feed(corrupted)
    for frame in out:
        # either a frame that was sent, or one that is literally present in the injected bytes
        assert frame in sent or encode_frame(frame.millivolts, frame.tap, frame.counter) in corrupted
    assert len(out) >= len(samples_) - 1 - len(noise_bytes) // 17


# --- commands -----------------------------------------------------------------------

def test_command_encoding_matches_the_contract():
    assert encode_tap_command(109) == b"T109\n"
    assert encode_tap_command(0) == b"T000\n"
    assert encode_vent() == b"V\n"
    assert Command(tap=218).encode() == b"T218\n"
    assert codec.VENT.encode() == b"V\n"


@pytest.mark.parametrize("tap", [-1, 256, 3.0, True])
def test_tap_command_rejects_taps_outside_0_to_255(tap):
    with pytest.raises(ProtocolError):
        encode_tap_command(tap)


def test_parse_command_round_trips_every_tap():
    for tap in range(256):
        assert parse_command(encode_tap_command(tap)) == Command(tap=tap)
    assert parse_command(b"V\n") == Command(tap=0, vent=True)
    assert parse_command(b"V").tap == 0


@pytest.mark.parametrize("line", [b"T256\n", b"T12\n", b"T1234\n", b"t100\n", b"X\n", b"\n", b"VV\n", b"T-12\n"])
def test_parse_command_rejects_anything_else(line):
    with pytest.raises(ProtocolError):
        parse_command(line)


def test_command_parser_streams_and_drops_bad_lines():
    parser = CommandParser()
    out = parser.feed(b"T10") + parser.feed(b"9\nV\nT300\ngarbage") + parser.feed(b"more garbage\nT001\r\n")
    assert out == [Command(109), codec.VENT, Command(1)]
    assert parser.good == 3 and parser.bad == 2


def test_command_parser_buffer_stays_bounded_under_endless_noise():
    parser = CommandParser()
    for _ in range(1000):
        assert parser.feed(b"x" * 100) == []
    assert len(parser._pending) <= codec.MAX_COMMAND_LENGTH
    assert parser.feed(b"\nT005\n") == [Command(5)]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.integers(0, 255), st.none()), max_size=20), st.binary(max_size=50))
def test_command_parser_never_invents_a_command(taps, noise_bytes):
    sent = b"".join(encode_vent() if t is None else encode_tap_command(t) for t in taps)
    clean_noise = bytes(c for c in noise_bytes if c not in b"TV\n")
    parser = CommandParser()
    out = parser.feed(sent + clean_noise + b"\n" + sent)
    expected = [codec.VENT if t is None else Command(t) for t in taps]
    assert out == expected + expected


def test_line_frame_rate_is_baud_over_170():
    assert line_frame_rate(9600) == pytest.approx(56.47, abs=0.01)
    assert line_frame_rate(115200) == pytest.approx(677.6, abs=0.1)
    with pytest.raises(ValueError):
        line_frame_rate(0)


@pytest.mark.parametrize("baud, expected_ms", [(9600, 17.708 + 5.208 + 2.0), (115200, 1.476 + 0.434 + 2.0)])
def test_link_latency_is_both_transmissions_and_the_hosts_allowance(baud, expected_ms):
    assert len(encode_tap_command(128)) == TAP_COMMAND_LENGTH
    assert link_latency(baud) * 1e3 == pytest.approx(expected_ms, abs=0.01)
    with pytest.raises(ValueError, match="baud"):
        link_latency(0)
