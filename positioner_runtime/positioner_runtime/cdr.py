"""The wire format of a cell's two 400 Hz streams, written and read without rclpy's message
conversion.

rclpy turns a message into the middleware's bytes (and back) through its Python message classes:
every field goes through a checking property, and the C layer walks the object. For the
simulator's ``actuator/state`` and the controller's ``actuator/drive`` that conversion cost as
much as the middleware's whole write or take (docs/performance.md, "Where a plant host's time
goes"). Both messages have a fixed layout, so their CDR is a ``struct`` format: publishing these
bytes (``Publisher.publish`` takes serialized bytes) and reading a raw take give the same messages
on the wire, the same type, topic and QoS, to every reader and writer, rclpy's or not.

CDR as the ROS 2 middleware writes it (OMG XCDR version 1, "plain CDR"): a 4-byte encapsulation
header (``00 01``: little endian, ``00 00``: big endian, then two option bytes), then the fields in
order, each aligned to its own size counted from the end of the header; a string is its length
(with the terminating NUL) as uint32, its bytes and the NUL. A sample in any other encapsulation
(XCDR2 from some other vendor's writer) is read through rclpy's own deserializer instead, so it is
never misread; bytes that are no such message raise
:class:`~positioner_runtime.errors.StreamError`.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64

from positioner_msgs.msg import ActuatorState
from positioner_runtime.errors import StreamError

#: Encapsulation header of plain CDR, little endian (what rmw_fastrtps writes on x86 and ARM).
CDR_LE = b'\x00\x01\x00\x00'
_LITTLE, _BIG = b'\x00\x01', b'\x00\x00'
_HEADER_BYTES = 4

_FLOAT64 = {_LITTLE: struct.Struct('<d'), _BIG: struct.Struct('>d')}
#: header.stamp (sec, nanosec) and the frame_id's length.
_STAMP = {_LITTLE: struct.Struct('<iII'), _BIG: struct.Struct('>iII')}
#: travel_mm, chamber_pressure_kpa, supply_pressure_kpa, drive, drive_source.
_STATE_VALUES = {_LITTLE: struct.Struct('<4dB'), _BIG: struct.Struct('>4dB')}
#: The longest frame_id read: far longer than any frame name, short of any buffer worth reading.
MAX_FRAME_ID_BYTES = 256


class StateFields(NamedTuple):
    """The fields of one ``positioner_msgs/ActuatorState``."""

    sec: int
    nanosec: int
    frame_id: str
    travel_mm: float
    chamber_pressure_kpa: float
    supply_pressure_kpa: float
    drive: float
    drive_source: int


def encode_float64(value: float) -> bytes:
    """A ``std_msgs/Float64`` of ``value``, serialized."""
    return CDR_LE + _FLOAT64[_LITTLE].pack(value)


def decode_float64(data: bytes) -> float:
    """The value of a serialized ``std_msgs/Float64``."""
    codec = _FLOAT64.get(bytes(data[:2]))
    if codec is None:
        return float(_deserialize(data, Float64).data)
    if len(data) < _HEADER_BYTES + codec.size:
        raise StreamError(f'a std_msgs/Float64 is 12 bytes of CDR, got {len(data)}')
    return codec.unpack_from(data, _HEADER_BYTES)[0]


class StateEncoder:
    """Serializes ``positioner_msgs/ActuatorState`` samples of one frame_id.

    The stamp and the frame_id come first, so everything from the five values on has one offset
    for a given frame_id, worked out once here.
    """

    def __init__(self, frame_id: str = ActuatorState.FRAME_ID) -> None:
        name = frame_id.encode() + b'\x00'
        end = _HEADER_BYTES + _STAMP[_LITTLE].size + len(name)
        padding = -(end - _HEADER_BYTES) % 8  # the first float64 on an 8-byte boundary
        self._struct = struct.Struct(f'<4siII{len(name)}s{padding}x4dB')
        self._name = name

    def encode(
        self,
        sec: int,
        nanosec: int,
        travel_mm: float,
        chamber_pressure_kpa: float,
        supply_pressure_kpa: float,
        drive: float,
        drive_source: int,
    ) -> bytes:
        """One sample, serialized."""
        return self._struct.pack(
            CDR_LE,
            sec,
            nanosec,
            len(self._name),
            self._name,
            travel_mm,
            chamber_pressure_kpa,
            supply_pressure_kpa,
            drive,
            drive_source,
        )


def decode_state(data: bytes) -> StateFields:
    """The fields of a serialized ``positioner_msgs/ActuatorState``."""
    kind = bytes(data[:2])
    stamp = _STAMP.get(kind)
    if stamp is None:
        msg = _deserialize(data, ActuatorState)
        return StateFields(
            msg.header.stamp.sec,
            msg.header.stamp.nanosec,
            msg.header.frame_id,
            msg.travel_mm,
            msg.chamber_pressure_kpa,
            msg.supply_pressure_kpa,
            msg.drive,
            msg.drive_source,
        )
    values = _STATE_VALUES[kind]
    if len(data) < _HEADER_BYTES + stamp.size:
        raise StreamError(f'{len(data)} bytes are too short for a positioner_msgs/ActuatorState')
    sec, nanosec, name_bytes = stamp.unpack_from(data, _HEADER_BYTES)
    name_start = _HEADER_BYTES + stamp.size
    if not 1 <= name_bytes <= MAX_FRAME_ID_BYTES:
        raise StreamError(
            f'positioner_msgs/ActuatorState: frame_id of {name_bytes} bytes (1 to '
            f'{MAX_FRAME_ID_BYTES} with its NUL)'
        )
    start = name_start + name_bytes
    start += -(start - _HEADER_BYTES) % 8
    if len(data) < start + values.size:
        raise StreamError(
            f'{len(data)} bytes are too short for a positioner_msgs/ActuatorState with a '
            f'frame_id of {name_bytes} bytes'
        )
    try:
        frame_id = bytes(data[name_start : name_start + name_bytes - 1]).decode()
    except UnicodeDecodeError as err:
        raise StreamError('positioner_msgs/ActuatorState: frame_id is not UTF-8') from err
    return StateFields(sec, nanosec, frame_id, *values.unpack_from(data, start))


class SampleHeader(NamedTuple):
    """``header`` of a :class:`StateSample`: its stamp a real ``builtin_interfaces/Time``, which
    the reader may put in a message of its own."""

    stamp: Time
    frame_id: str


class StateSample(NamedTuple):
    """A serialized ``positioner_msgs/ActuatorState`` read into the attributes a reader of the
    message uses (``sample.header.stamp``, ``sample.travel_mm``, ...), at a fraction of the cost
    of rclpy's message conversion."""

    header: SampleHeader
    travel_mm: float
    chamber_pressure_kpa: float
    supply_pressure_kpa: float
    drive: float
    drive_source: int


def state_sample(data: bytes) -> StateSample:
    """The :class:`StateSample` of a serialized ``positioner_msgs/ActuatorState``."""
    fields = decode_state(data)
    return StateSample(
        SampleHeader(Time(sec=fields.sec, nanosec=fields.nanosec), fields.frame_id),
        *fields[3:],
    )


def _deserialize(data: bytes, msg_type: type) -> object:
    """rclpy's deserializer, for the encapsulations this module does not read itself."""
    try:
        return deserialize_message(bytes(data), msg_type)
    except RuntimeError as err:  # rclpy's RMWError
        raise StreamError(
            f'not a serialized {msg_type.__module__.split(".")[0]}/{msg_type.__name__}: '
            f'{len(data)} bytes, encapsulation {bytes(data[:2]).hex() or "none"}'
        ) from err
