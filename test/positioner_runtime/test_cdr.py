"""The streams' hand-written CDR: byte for byte what rclpy's serializer writes (but the alignment
padding, which rclpy leaves as its buffer had it), read by rclpy's deserializer as the message, and
read back as that deserializer reads, for every value; bytes that are no such message raise
StreamError."""

from __future__ import annotations

import struct

import pytest
from builtin_interfaces.msg import Time
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64

from positioner_msgs.msg import ActuatorState
from positioner_runtime.cdr import (
    MAX_FRAME_ID_BYTES,
    StateEncoder,
    StateFields,
    decode_float64,
    decode_state,
    encode_float64,
)
from positioner_runtime.errors import StreamError

doubles = st.floats(allow_nan=True, allow_infinity=True)
frame_ids = st.text(
    st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'), max_size=40
).filter(lambda text: len(text.encode()) < MAX_FRAME_ID_BYTES)
states = st.builds(
    StateFields,
    sec=st.integers(-(2**31), 2**31 - 1),
    nanosec=st.integers(0, 2**32 - 1),
    frame_id=frame_ids,
    travel_mm=doubles,
    chamber_pressure_kpa=doubles,
    supply_pressure_kpa=doubles,
    drive=doubles,
    drive_source=st.integers(0, 255),
)


def message_of(fields: StateFields) -> ActuatorState:
    msg = ActuatorState(
        travel_mm=fields.travel_mm,
        chamber_pressure_kpa=fields.chamber_pressure_kpa,
        supply_pressure_kpa=fields.supply_pressure_kpa,
        drive=fields.drive,
        drive_source=fields.drive_source,
    )
    msg.header.stamp = Time(sec=fields.sec, nanosec=fields.nanosec)
    msg.header.frame_id = fields.frame_id
    return msg


def same(a: StateFields, b: StateFields) -> bool:
    """Equal field by field, a NaN equal to a NaN of the same bits."""
    return a[:3] == b[:3] and struct.pack('<4dB', *a[3:]) == struct.pack('<4dB', *b[3:])


def without_padding(data: bytes, frame_id: str) -> bytes:
    """``data`` less the padding between the frame_id and the first float64."""
    end = 16 + len(frame_id.encode()) + 1
    return data[:end] + data[end + (-(end - 4) % 8) :]


@settings(max_examples=300, deadline=None)
@given(states)
def test_an_encoded_state_is_rclpys_serialization_byte_for_byte(fields):
    encoded = StateEncoder(fields.frame_id).encode(fields.sec, fields.nanosec, *fields[3:])
    rclpys = serialize_message(message_of(fields))
    assert len(encoded) == len(rclpys)
    assert without_padding(encoded, fields.frame_id) == without_padding(rclpys, fields.frame_id)
    msg = deserialize_message(encoded, ActuatorState)
    assert same(
        StateFields(
            msg.header.stamp.sec,
            msg.header.stamp.nanosec,
            msg.header.frame_id,
            msg.travel_mm,
            msg.chamber_pressure_kpa,
            msg.supply_pressure_kpa,
            msg.drive,
            msg.drive_source,
        ),
        fields,
    )


def test_the_default_frame_is_the_messages_own():
    encoder = StateEncoder()
    fields = StateFields(3, 4, ActuatorState.FRAME_ID, 1.0, 2.0, 3.0, -0.5, 2)
    encoded = encoder.encode(3, 4, *fields[3:])
    assert without_padding(encoded, 'stem') == without_padding(
        serialize_message(message_of(fields)), 'stem'
    )


@settings(max_examples=300, deadline=None)
@given(states)
def test_a_serialized_state_decodes_to_its_fields(fields):
    assert same(decode_state(serialize_message(message_of(fields))), fields)


@settings(max_examples=100, deadline=None)
@given(states)
def test_a_big_endian_state_decodes_to_the_same_fields(fields):
    name = fields.frame_id.encode() + b'\x00'
    padding = -(12 + len(name)) % 8
    big = struct.pack(
        f'>2s2xiII{len(name)}s{padding}x4dB',
        b'\x00\x00',
        fields.sec,
        fields.nanosec,
        len(name),
        name,
        *fields[3:],
    )
    assert same(decode_state(big), fields)


@settings(max_examples=200, deadline=None)
@given(doubles)
def test_a_drive_encodes_and_decodes_as_rclpy_does(value):
    assert encode_float64(value) == serialize_message(Float64(data=value))
    decoded = decode_float64(serialize_message(Float64(data=value)))
    assert struct.pack('<d', decoded) == struct.pack('<d', value)
    assert struct.pack('>d', decode_float64(b'\x00\x00\x00\x00' + struct.pack('>d', value))) == (
        struct.pack('>d', value)
    )


def test_another_encapsulation_is_read_by_rclpys_deserializer():
    other = b'\x00\x07\x00\x00' + struct.pack('<d', 2.5)
    assert decode_float64(other) == deserialize_message(other, Float64).data


@pytest.mark.parametrize(
    'data',
    [
        # every cut of a whole state; ours, not rclpy's bytes: rclpy leaves the padding before the
        # first float64 uninitialised, and test ids must be the same in every process (xdist)
        *(StateEncoder('stem').encode(1, 2, 1.0, 2.0, 3.0, 0.5, 1)[:n] for n in range(0, 61)),
        # a frame_id's length far beyond the bytes, and one of no bytes (not even its NUL)
        b'\x00\x01\x00\x00' + struct.pack('<iII', 1, 2, 2**31) + b'\x00' * 64,
        b'\x00\x01\x00\x00' + struct.pack('<iII', 1, 2, 0) + b'\x00' * 64,
        b'\x00\x01\x00\x00' + struct.pack('<iII', 1, 2, 3) + b'\xff\xfe\x00' + b'\x00' * 48,
    ],
)
def test_bytes_that_are_no_state_raise_a_stream_error(data):
    with pytest.raises(StreamError):
        decode_state(data)


@pytest.mark.parametrize('data', [b'', b'\x00\x01\x00\x00', b'\x00\x01\x00\x00\x01\x02\x03'])
def test_bytes_that_are_no_drive_raise_a_stream_error(data):
    with pytest.raises(StreamError):
        decode_float64(data)
