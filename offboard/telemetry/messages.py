"""Telemetry messages and their compact binary encoding.

Every message is a dataclass of SI floats (NED inertial frame, FRD body frame,
quaternions w, x, y, z; ``t`` is flight time in seconds). On the wire a sample
is published on ``hexa/<vehicle_id>/<topic>`` with the payload::

    u8 schema version | u8 topic id | little-endian struct body [| strings]

Strings (``status`` only) are appended as ``u8 length + UTF-8 bytes``
(truncated to 255 bytes). The key says the type; the topic id in the payload
lets a decoder refuse a payload published on the wrong key.

``decode`` raises :class:`DecodeError` (a ``ValueError``) for anything it
cannot decode; subscribers count and skip those samples.

Pure code: no I/O, no zenoh.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from typing import ClassVar, Sequence, Union

SCHEMA_VERSION = 1
KEY_PREFIX = "hexa"
_NAN = math.nan


class DecodeError(ValueError):
    """A payload or key that is not a valid telemetry sample."""


# --------------------------------------------------------------------------
# Messages
# --------------------------------------------------------------------------

@dataclass(slots=True)
class State:
    """Fused vehicle state."""

    TOPIC: ClassVar[str] = "state"
    t: float = 0.0
    pos: Sequence[float] = (0.0, 0.0, 0.0)           # m, NED
    quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0)     # w, x, y, z (body FRD -> NED)
    vel: Sequence[float] = (0.0, 0.0, 0.0)           # m/s, NED
    omega: Sequence[float] = (0.0, 0.0, 0.0)         # rad/s, FRD


@dataclass(slots=True)
class Force:
    """Normal interaction force along the contact normal."""

    TOPIC: ClassVar[str] = "force"
    t: float = 0.0
    f_cmd: float = 0.0         # N, commanded normal force into the surface
    f_est: float = 0.0         # N, observer estimate
    f_true: float = _NAN       # N, plant truth (NaN on real hardware)
    tracking_on: bool = False


@dataclass(slots=True)
class Energy:
    """Energy tank and storage functions."""

    TOPIC: ClassVar[str] = "energy"
    t: float = 0.0
    tank_J: float = 0.0
    tank_min_J: float = 0.0    # E-
    tank_max_J: float = 0.0    # E+
    h_cl_J: float = 0.0
    h_obs_J: float = 0.0
    alpha: int = 0             # 0/1
    beta: int = 0              # 0/1
    excess_J: float = _NAN     # passivity margin from plant truth (<= 0 passive; NaN on hw)


@dataclass(slots=True)
class Rotors:
    """Rotor thrusts and commands."""

    TOPIC: ClassVar[str] = "rotors"
    t: float = 0.0
    thrust: Sequence[float] = (0.0,) * 6   # N
    cmd: Sequence[float] = (0.0,) * 6      # normalised 0..1
    limit_N: float = 0.0                   # max thrust per rotor
    saturated: int = 0                     # bit i set: rotor i+1 at a limit


@dataclass(slots=True)
class Status:
    """Mode, mission phase and link health."""

    TOPIC: ClassVar[str] = "status"
    t: float = 0.0
    vehicle_id: str = ""
    mode: str = ""
    armed: bool = False
    phase: str = ""
    failsafe: bool = False
    state_rate_hz: float = 0.0
    latency_ms: float = _NAN
    drops: int = 0
    bad_packets: int = 0
    state_age_ms: float = _NAN


Message = Union[State, Force, Energy, Rotors, Status]
MESSAGE_TYPES: tuple[type, ...] = (State, Force, Energy, Rotors, Status)
TOPICS: dict[str, type] = {cls.TOPIC: cls for cls in MESSAGE_TYPES}
_TOPIC_ID = {"state": 1, "force": 2, "energy": 3, "rotors": 4, "status": 5}
_ID_TOPIC = {v: k for k, v in _TOPIC_ID.items()}


# --------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------

_HDR = struct.Struct("<BB")
_STATE = struct.Struct("<BB14d")
_FORCE = struct.Struct("<BB4d?")
_ENERGY = struct.Struct("<BB6dBBd")
_ROTORS = struct.Struct("<BB14dB")
_STATUS = struct.Struct("<BBd??ddIId")   # strings follow: vehicle_id, mode, phase
_V = SCHEMA_VERSION


def _pack_state(m: State) -> bytes:
    p, q, v, w = m.pos, m.quat, m.vel, m.omega
    return _STATE.pack(_V, 1, m.t, p[0], p[1], p[2], q[0], q[1], q[2], q[3],
                       v[0], v[1], v[2], w[0], w[1], w[2])


def _pack_force(m: Force) -> bytes:
    return _FORCE.pack(_V, 2, m.t, m.f_cmd, m.f_est, m.f_true, bool(m.tracking_on))


def _pack_energy(m: Energy) -> bytes:
    return _ENERGY.pack(_V, 3, m.t, m.tank_J, m.tank_min_J, m.tank_max_J, m.h_cl_J,
                        m.h_obs_J, 1 if m.alpha else 0, 1 if m.beta else 0, m.excess_J)


def _pack_rotors(m: Rotors) -> bytes:
    return _ROTORS.pack(_V, 4, m.t, *m.thrust[:6], *m.cmd[:6], m.limit_N,
                        int(m.saturated) & 0x3F)


def _str(s: str) -> bytes:
    b = str(s).encode("utf-8")[:255]
    return bytes((len(b),)) + b


def _pack_status(m: Status) -> bytes:
    body = _STATUS.pack(_V, 5, m.t, bool(m.armed), bool(m.failsafe), m.state_rate_hz,
                        m.latency_ms, _u32(m.drops), _u32(m.bad_packets), m.state_age_ms)
    return body + _str(m.vehicle_id) + _str(m.mode) + _str(m.phase)


def _u32(n: int) -> int:
    return min(max(int(n), 0), 0xFFFFFFFF)


_PACKERS = {State: _pack_state, Force: _pack_force, Energy: _pack_energy,
            Rotors: _pack_rotors, Status: _pack_status}


def encode(msg: Message) -> bytes:
    """Encode a message to its payload. Raises TypeError/ValueError/struct.error
    for a malformed message (wrong type, short vectors, non-numbers)."""
    try:
        packer = _PACKERS[type(msg)]
    except KeyError:
        raise TypeError(f"not a telemetry message: {type(msg).__name__}") from None
    try:
        return packer(msg)
    except IndexError as e:
        raise ValueError(f"{type(msg).__name__}: vector field too short") from e


# --------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------

def _unpack(st: struct.Struct, data: bytes, name: str) -> tuple:
    if len(data) != st.size:
        raise DecodeError(f"{name}: payload is {len(data)} bytes, expected {st.size}")
    return st.unpack(data)


def _dec_state(data: bytes) -> State:
    v = _unpack(_STATE, data, "state")
    return State(v[2], v[3:6], v[6:10], v[10:13], v[13:16])


def _dec_force(data: bytes) -> Force:
    v = _unpack(_FORCE, data, "force")
    return Force(*v[2:])


def _dec_energy(data: bytes) -> Energy:
    v = _unpack(_ENERGY, data, "energy")
    return Energy(*v[2:])


def _dec_rotors(data: bytes) -> Rotors:
    v = _unpack(_ROTORS, data, "rotors")
    return Rotors(v[2], v[3:9], v[9:15], v[15], v[16])


def _dec_status(data: bytes) -> Status:
    n = _STATUS.size
    if len(data) < n + 3:
        raise DecodeError(f"status: payload is {len(data)} bytes, expected >= {n + 3}")
    v = _STATUS.unpack_from(data)
    strings = []
    i = n
    for _ in range(3):
        if i >= len(data):
            raise DecodeError("status: truncated string")
        ln = data[i]
        j = i + 1 + ln
        if j > len(data):
            raise DecodeError("status: truncated string")
        try:
            strings.append(data[i + 1:j].decode("utf-8"))
        except UnicodeDecodeError as e:
            raise DecodeError(f"status: bad UTF-8 string ({e.reason})") from None
        i = j
    if i != len(data):
        raise DecodeError(f"status: {len(data) - i} trailing bytes")
    t, armed, failsafe, rate, lat, drops, bad, age = v[2:]
    return Status(t, strings[0], strings[1], armed, strings[2], failsafe,
                  rate, lat, drops, bad, age)


_DECODERS = {"state": _dec_state, "force": _dec_force, "energy": _dec_energy,
             "rotors": _dec_rotors, "status": _dec_status}


def decode(topic: str, payload: bytes | bytearray | memoryview) -> Message:
    """Decode the payload of a sample published on ``hexa/<id>/<topic>``.

    Raises DecodeError for an unknown topic, a foreign schema version, a
    payload of another topic, or a truncated / oversized / garbage payload.
    """
    data = bytes(payload)
    dec = _DECODERS.get(topic)
    if dec is None:
        raise DecodeError(f"unknown topic {topic!r}")
    if len(data) < _HDR.size:
        raise DecodeError(f"{topic}: payload is {len(data)} bytes, too short for a header")
    ver, tid = _HDR.unpack_from(data)
    if ver != SCHEMA_VERSION:
        raise DecodeError(f"{topic}: schema version {ver}, this decoder reads {SCHEMA_VERSION}")
    if tid != _TOPIC_ID[topic]:
        raise DecodeError(f"{topic}: payload is a {_ID_TOPIC.get(tid, f'#{tid}')!r} message")
    return dec(data)


# --------------------------------------------------------------------------
# Keys and helpers
# --------------------------------------------------------------------------

_BAD_CHUNK_CHARS = set("/*$?#")


def validate_vehicle_id(vehicle_id: str) -> str:
    """Return vehicle_id if it can be one key chunk, else raise ValueError."""
    if not isinstance(vehicle_id, str) or not vehicle_id or (_BAD_CHUNK_CHARS & set(vehicle_id)) \
            or vehicle_id.strip() != vehicle_id:
        raise ValueError(f"invalid vehicle id {vehicle_id!r}: must be a non-empty name "
                         "without '/', '*', '$', '?', '#' or surrounding spaces")
    return vehicle_id


def key_for(vehicle_id: str, topic: str) -> str:
    return f"{KEY_PREFIX}/{vehicle_id}/{topic}"


def liveliness_key(vehicle_id: str) -> str:
    return f"{KEY_PREFIX}/{vehicle_id}"


def parse_key(key: str) -> tuple[str, str]:
    """``hexa/<vehicle>/<topic>`` -> (vehicle, topic); DecodeError otherwise."""
    parts = str(key).split("/")
    if len(parts) != 3 or parts[0] != KEY_PREFIX or not parts[1] or not parts[2]:
        raise DecodeError(f"not a telemetry key: {key!r}")
    return parts[1], parts[2]


def to_dict(msg: Message) -> dict:
    """Plain JSON-friendly dict (vectors as lists, NaN/inf as None)."""
    out = {}
    for f in fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, (tuple, list)) or hasattr(v, "tolist"):
            v = [_clean(x) for x in (v.tolist() if hasattr(v, "tolist") else v)]
        else:
            v = _clean(v)
        out[f.name] = v
    return out


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item"):           # numpy scalar
        v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            return None
    return v
