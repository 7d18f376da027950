"""PX4's uORB messages as its zenoh bridge puts them on the wire (layer 2, no I/O).

Definitions: the ``.msg`` files in ``msg/`` (PX4's own, copied unchanged
from px4_msgs commit b088bd069cd7 = PX4 main 8765275b5d1a of 2026-03-18, the
build family the observed wire capture in ``px4-zenoh-observed.md`` came
from: every type hash there matches these files).  They are parsed and
(de)serialised by ``rosbags``' type system (CDR, XCDR1 alignment, as
rmw_zenoh and PX4's CycloneDDS serialiser write it); the RIHS01 type hashes
are ``rosbags``' REP 2011 implementation over the same definitions.

On the wire (PX4 ``src/modules/zenoh``):

- payload: 4-byte encapsulation header ``00 01 00 00`` (CDR little endian),
  the message, then *trailing bytes that are not part of it* (PX4 sends its
  whole serialisation buffer); a decoder reads the message and ignores the
  rest.
- attachment (rmw_zenoh): 33 bytes, packed little endian: int64 sequence
  number, int64 source timestamp (ns), uint8 GID length (16), 16-byte GID.
- data key: ``<domain>/fmu/{in,out}/<topic>/px4_msgs::msg::dds_::<Type>_/RIHS01_<hash>``.
- liveliness tokens (rmw_zenoh graph): one node token
  ``@ros2_lv/<domain>/<zid>/0/0/NN/%/%/px4_<guid>`` and one per publisher
  (``MP``) and subscriber (``MS``):
  ``@ros2_lv/<domain>/<zid>/0/11/MP/%/%/px4_<guid>/%fmu%out%<topic>/px4_msgs::msg::dds_::<Type>_/RIHS01_<hash>/::,7:,:,:,,``.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_typestore, get_types_from_msg

MSG_DIR = Path(__file__).with_name("msg")
PX4_RELEASE = "PX4 main 8765275b5d1a (2026-03-18; px4_msgs b088bd069cd7)"
# PX4 releases whose definitions ship here: name -> (overlay folder in msg/, what it is).
# Every other message the app uses has the same definition (same type hash) in all of them.
RELEASES = {
    "main-8765275b": (None, PX4_RELEASE + ", the observed SITL build"),
    "v1.17": ("releases/v1.17", "PX4 release/1.17 a64536802b5a (px4_msgs 86d8239e962f): VehicleStatus v1"),
    "v1.18": ("releases/v1.18", "PX4 release/1.18 993f542f4d97 (px4_msgs 598c7aad7b23): VehicleStatus v4"),
}
DEFAULT_RELEASE = "main-8765275b"
PACKAGE = "px4_msgs"
KEY_TYPE_PREFIX = "px4_msgs::msg::dds_::"
CDR_LE_HEADER = b"\x00\x01\x00\x00"
ATTACHMENT = struct.Struct("<qqB16s")          # 33 bytes
GID_SIZE = 16
# PX4 serialises into a buffer of 4 + sizeof(uORB struct) + margin and sends
# all of it; the plant reproduces the 84 bytes seen for a 56-byte vehicle_attitude
TRAILING_MARGIN = 24


class DecodeError(ValueError):
    """A payload that is not the message it claims to be (one line)."""


class VersionMismatch(ValueError):
    """The other side speaks another PX4 message version (one line naming it)."""


@dataclass(frozen=True)
class Topic:
    name: str            # uORB topic, e.g. "vehicle_odometry"
    direction: str       # "out" (PX4 publishes) | "in" (PX4 subscribes)
    type: str            # message type, e.g. "VehicleOdometry"

    @property
    def path(self) -> str:
        return f"fmu/{self.direction}/{self.name}"


# what the app reads and writes (PX4's dds_topics.yaml names)
TOPICS = {t.name: t for t in (
    Topic("vehicle_odometry", "out", "VehicleOdometry"),
    Topic("vehicle_status", "out", "VehicleStatus"),
    Topic("vehicle_command_ack", "out", "VehicleCommandAck"),
    Topic("vehicle_land_detected", "out", "VehicleLandDetected"),
    Topic("vehicle_attitude", "out", "VehicleAttitude"),
    Topic("offboard_control_mode", "in", "OffboardControlMode"),
    Topic("actuator_motors", "in", "ActuatorMotors"),
    Topic("vehicle_command", "in", "VehicleCommand"),
)}

# measured on a real PX4 SITL (px4-zenoh-observed.md); tests hold the
# definitions in msg/ to these
OBSERVED_HASHES = {
    "ActuatorMotors": "RIHS01_78573ab1d26b08f3f494a16476cc896af5f8dceb64f6f723b4a2533ff2fbd321",
    "OffboardControlMode": "RIHS01_e87463f252f320d2f197d1feadd643b8645e5ef53a2b158dccfdf11372e00f9f",
    "VehicleCommand": "RIHS01_1f0ab537807e2e20e04826633ea2c52e5431bea8eb0187152ff23bd07f1dd30b",
    "VehicleAttitude": "RIHS01_9af74ac6c01335f3a8612e3579d4eaa89a9d81550d933ed057f5d6252dc7e50c",
    "VehicleCommandAck": "RIHS01_36038d69f9db90980fb8fe154f27f22dffed0c35e530b32413cf0456aa8a29e2",
    "VehicleLandDetected": "RIHS01_ced22fc1699e2a3746a1fa86aa4b5463b42f5b9c97e7913063365a04d8324901",
    "VehicleOdometry": "RIHS01_4295b96ad312084aa35c84bdcec65ba2f57eb4f6a293d57d52d95acbe99ff817",
    "VehicleStatus": "RIHS01_b98c704379561e2bfa2a83902bea00bb14357240659617df3a8be1e209747e97",
}

_SIZES = {"bool": 1, "int8": 1, "uint8": 1, "byte": 1, "char": 1, "int16": 2, "uint16": 2,
          "int32": 4, "uint32": 4, "float32": 4, "int64": 8, "uint64": 8, "float64": 8}


def full_name(typ: str) -> str:
    return f"{PACKAGE}/msg/{typ}"


class Registry:
    """PX4's message types from one directory of ``.msg`` files."""

    def __init__(self, release: str = DEFAULT_RELEASE, msg_dir: Path = MSG_DIR):
        if release not in RELEASES:
            raise ValueError(f"PX4 release {release!r}: known are {', '.join(RELEASES)}")
        self.release = release
        overlay = RELEASES[release][0]
        self.store = get_typestore(Stores.EMPTY)
        self.texts: dict[str, str] = {}
        types = {}
        for t in sorted({tp.type for tp in TOPICS.values()}):
            f = msg_dir / overlay / f"{t}.msg" if overlay else None
            text = (f if f is not None and f.exists() else msg_dir / f"{t}.msg").read_text()
            self.texts[t] = text
            types.update(get_types_from_msg(text, full_name(t)))
        self.store.register(types)
        self.cls = {t: self.store.types[full_name(t)] for t in self.texts}
        self._defs = {t: self.store.get_msgdef(full_name(t)) for t in self.texts}
        self.hashes = {t: self.store.hash_rihs01(full_name(t)) for t in self.texts}
        self.struct_size = {t: _uorb_size(self.store, full_name(t)) for t in self.texts}

    # -- CDR ------------------------------------------------------------------
    def encode(self, typ: str, msg, trailing: int = 0) -> bytes:
        """CDR little endian with its 4-byte header, then ``trailing`` zero bytes."""
        body = self.store.serialize_cdr(msg, full_name(typ), little_endian=True)
        return bytes(body) + bytes(trailing) if trailing else bytes(body)

    def encode_like_px4(self, typ: str, msg) -> bytes:
        """What PX4's bridge sends: the message padded to its whole buffer."""
        body = self.store.serialize_cdr(msg, full_name(typ), little_endian=True)
        total = 4 + self.struct_size[typ] + TRAILING_MARGIN
        return bytes(body) + bytes(max(0, total - len(body)))

    def decode(self, typ: str, payload) -> object:
        """The message at the start of ``payload``; bytes after it are ignored
        (PX4 sends them).  DecodeError for a bad header or a short payload."""
        mv = memoryview(payload)
        if len(mv) < 4:
            raise DecodeError(f"{typ}: {len(mv)}-byte payload, shorter than the CDR header")
        hdr = bytes(mv[:2])
        if hdr == b"\x00\x01":
            fn = self._defs[typ].deserialize_cdr_le
        elif hdr == b"\x00\x00":
            fn = self._defs[typ].deserialize_cdr_be
        else:
            raise DecodeError(f"{typ}: encapsulation {hdr.hex()} is not plain CDR (0000/0001)")
        try:
            msg, pos = fn(mv[4:], 0, self._defs[typ].cls, self.store)
        except (struct.error, ValueError, IndexError, UnicodeDecodeError) as e:
            raise DecodeError(f"{typ}: {len(mv)}-byte payload does not hold the message ({e})") from None
        if pos > len(mv) - 4:
            raise DecodeError(f"{typ}: {len(mv)}-byte payload is shorter than the message")
        return msg

    def new(self, typ: str, **fields):
        """A message with every field zero (arrays of the right size) but ``fields``."""
        return self.cls[typ](**{**self._zeros(typ), **fields})

    @lru_cache(maxsize=None)
    def _zero_template(self, typ: str) -> tuple:
        import numpy as np
        out = []
        for name, desc in self.store.fielddefs[full_name(typ)][1]:
            kind = desc[0]
            if kind == 1:            # base type
                t = desc[1][0]
                out.append((name, False if t == "bool" else (0.0 if t.startswith("float") else 0), None))
            elif kind == 3:          # fixed array
                t = desc[1][0][1][0]
                out.append((name, None, (desc[1][1], np.dtype(_NP[t]))))
            else:
                raise TypeError(f"{typ}.{name}: field kind {kind} not used by PX4's flat messages")
        return tuple(out)

    def _zeros(self, typ: str) -> dict:
        import numpy as np
        return {n: (np.zeros(*a) if a is not None else v) for n, v, a in self._zero_template(typ)}

    # -- keys -----------------------------------------------------------------
    def key(self, topic: str, domain: int = 0) -> str:
        t = TOPICS[topic]
        return f"{int(domain)}/{t.path}/{KEY_TYPE_PREFIX}{t.type}_/{self.hashes[t.type]}"

    def check_observed(self) -> list[str]:
        """Types whose hash differs from the observed PX4 build (empty: none)."""
        return [f"{t}: {self.hashes[t]} != observed {h}" for t, h in OBSERVED_HASHES.items()
                if self.hashes.get(t) != h]


_NP = {"bool": "?", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2", "int32": "i4",
       "uint32": "u4", "int64": "i8", "uint64": "u8", "float32": "f4", "float64": "f8"}


def _uorb_size(store, name: str) -> int:
    """sizeof the uORB struct: PX4 orders fields by size, so only the end pads (to 8)."""
    n = 0
    for _, desc in store.fielddefs[name][1]:
        if desc[0] == 1:
            n += _SIZES[desc[1][0]]
        elif desc[0] == 3:
            n += _SIZES[desc[1][0][1][0]] * desc[1][1]
    return (n + 7) // 8 * 8


@lru_cache(maxsize=None)
def registry(release: str = DEFAULT_RELEASE) -> Registry:
    """The registry of one PX4 release (default: the one named in PX4_RELEASE)."""
    return Registry(release)


def release_speaking(typ: str, type_hash: str) -> Registry | None:
    """The registry of a known PX4 release whose ``typ`` has this hash, if any."""
    for name in RELEASES:
        r = registry(name)
        if r.hashes.get(typ) == type_hash:
            return r
    return None


# ---- keys and liveliness tokens --------------------------------------------
@dataclass(frozen=True)
class DataKey:
    domain: int
    direction: str
    topic: str
    type: str
    type_hash: str


def parse_key(key: str) -> DataKey:
    """``0/fmu/out/vehicle_odometry/px4_msgs::msg::dds_::VehicleOdometry_/RIHS01_...``."""
    parts = str(key).split("/")
    if len(parts) != 6 or parts[1] != "fmu" or parts[2] not in ("in", "out") or not parts[0].isdigit():
        raise DecodeError(f"key {key!r} is not <domain>/fmu/<in|out>/<topic>/<type>/<hash>")
    typ = parts[4]
    if not (typ.startswith(KEY_TYPE_PREFIX) and typ.endswith("_")):
        raise DecodeError(f"key {key!r}: type {typ!r} is not {KEY_TYPE_PREFIX}<Type>_")
    return DataKey(int(parts[0]), parts[2], parts[3], typ[len(KEY_TYPE_PREFIX):-1], parts[5])


def node_token(domain: int, zid: str, guid: str) -> str:
    return f"@ros2_lv/{int(domain)}/{zid}/0/0/NN/%/%/px4_{guid}"


def entity_token(reg: Registry, domain: int, zid: str, guid: str, topic: str, publisher: bool) -> str:
    t = TOPICS[topic]
    mangled = "%" + t.path.replace("/", "%")
    return (f"@ros2_lv/{int(domain)}/{zid}/0/11/{'MP' if publisher else 'MS'}/%/%/px4_{guid}/"
            f"{mangled}/{KEY_TYPE_PREFIX}{t.type}_/{reg.hashes[t.type]}/::,7:,:,:,,")


@dataclass(frozen=True)
class EntityToken:
    kind: str            # "MP" | "MS"
    topic_path: str      # "fmu/out/vehicle_odometry"
    type: str
    type_hash: str


def parse_entity_token(key: str) -> EntityToken | None:
    """An rmw_zenoh publisher/subscriber token, or None for anything else."""
    p = str(key).split("/")
    if len(p) < 13 or p[0] != "@ros2_lv" or p[5] not in ("MP", "MS"):
        return None
    typ = p[10]
    if not (typ.startswith(KEY_TYPE_PREFIX) and typ.endswith("_")):
        return None
    return EntityToken(p[5], p[9].strip("%").replace("%", "/"), typ[len(KEY_TYPE_PREFIX):-1], p[11])


def check_peer_hash(reg: Registry, topic: str, type_hash: str) -> None:
    """VersionMismatch naming the topic and both hashes unless they agree."""
    t = TOPICS[topic]
    mine = reg.hashes[t.type]
    if type_hash != mine:
        raise VersionMismatch(
            f"/fmu/{t.direction}/{topic}: the vehicle uses {t.type} {type_hash}, this stack speaks {mine} "
            f"({RELEASES[reg.release][1]}) and knows PX4 {', '.join(RELEASES)}: another PX4 message version; "
            f"fly a PX4 of a known release or add its definitions to offboard/px4_zenoh/msg/releases/")


def peer_registry(reg: Registry, topic: str, type_hash: str) -> Registry:
    """The registry that decodes ``topic`` with this type hash: ``reg``, or a
    known PX4 release whose definition has that hash; VersionMismatch if none."""
    if reg.hashes[TOPICS[topic].type] == type_hash:
        return reg
    other = release_speaking(TOPICS[topic].type, type_hash)
    if other is None:
        check_peer_hash(reg, topic, type_hash)
    return other


# ---- the rmw_zenoh attachment --------------------------------------------------
@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    timestamp_ns: int
    gid: bytes

    def pack(self) -> bytes:
        return ATTACHMENT.pack(self.sequence_number, self.timestamp_ns, GID_SIZE, self.gid)


def unpack_attachment(data) -> Attachment:
    if data is None or len(data) != ATTACHMENT.size:
        raise DecodeError(f"attachment of {0 if data is None else len(data)} bytes, expected {ATTACHMENT.size}")
    seq, ts, n, gid = ATTACHMENT.unpack(bytes(data))
    if n != GID_SIZE:
        raise DecodeError(f"attachment GID length {n}, expected {GID_SIZE}")
    return Attachment(seq, ts, gid)
