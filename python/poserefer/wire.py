"""The PoseRefer wire format (schema version 3) in plain Python: every message kind of
`messages/LAYOUT.md` as a dataclass with `encode` and `decode`.

A message is one fixed-size block of little-endian bytes, the in-memory form of the Rust
`#[repr(C)]` struct; the same bytes travel as an iceoryx2 sample and as a Zenoh payload.
`decode` validates exactly as the Rust decoder (`poserefer_messages::decode`) does, with the
same checks in the same order: the size first (`Truncated`, `TrailingBytes`), then the header
(`Magic`, `Version`, `Kind`, the reserved word), then the body's lengths, texts, numbers and
choices, field by field as the Rust type's `check`. Each failure raises a `WireError` subclass
named like the Rust `DecodeError` variant, carrying its field and values (`Range("mode",
value=4)`); `golden` tests in the Rust workspace hold both sides to the same answers.

`encode` writes the bytes and then decodes them, so it raises the same errors for a value the
Rust decoder would refuse (and `Length` for a text or list longer than its field). The header's
magic, schema version and kind are stamped by `encode` (as the Rust publisher stamps them);
`sequence`, `event_time_ns` and `source` are the caller's.

Counts are the lengths of the lists (`PoseFrame.joints`, `SceneGraph.objects`,
`Decision.ranked_*`); the unused slots of each array are zeros on the wire. Floats are Python
floats holding binary32 values after a decode (a decode and an encode give back the bytes).
Reserved words are not fields here: they are zero on the wire, and checked.

No third-party package is needed.

    from poserefer import wire
    f = wire.PoseFrame(frame_index=0, recording_id="cam-0", joints=[(0.0, 1.0, 2.0)])
    b = f.encode()                  # 776 bytes
    g = wire.PoseFrame.decode(b)    # == f but for the stamped header
    m = wire.decode(b)              # any kind, by its header
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import ClassVar, Dict, List, Sequence, Tuple, Type

MAGIC = 0x46455250  # b"PREF" read as a little-endian u32
SCHEMA_VERSION = 3
HEADER_TYPE_NAME = "poserefer/Header/v1"
HEADER_SIZE = 32

MAX_JOINTS = 55
MAX_OBJECTS = 64
MAX_CONFIGS = 12
MAX_WORDS = 128
AFFORDANCE_FEATURES = 6

# Text<N> is a u32 byte length and N bytes (UTF-8, then zeros); these are the N.
SHORT_TEXT = 28
ID_TEXT = 60
OBJECT_ID_TEXT = 60
BUNDLE_TEXT = 68
UTTERANCE_TEXT = 2044
PHRASE_TEXT = 252
STATUS_TEXT = 124
ARGS_TEXT = 1020
STATUS_LONG_TEXT = 2012

# The recording id of the end-of-recording mark that ends a whole replay.
END_OF_STREAM = "*"


class MessageKind(IntEnum):
    """The header's `kind`."""

    POSE_FRAME = 1
    SCENE_GRAPH = 2
    REFERENCE_CUE = 3
    GROUND_TRUTH = 4
    POSE_SCORES = 5
    TEXT_SCORES = 6
    DECISION = 7
    END_OF_RECORDING = 8
    STAGE_HEALTH = 9
    STAGE_METRICS = 10
    CONTROL = 11
    CONTROL_REPLY = 12


class Mode(IntEnum):
    """`Decision.mode`: what the decision was decided from."""

    FUSED = 0
    POSE_ONLY = 1
    TEXT_ONLY = 2
    NONE = 3  # nothing could score it: no ranking, `reason` says why

    @property
    def label(self) -> str:
        """The name the scorer's files and the logs use (`fused`, `pose_only`, ...)."""
        return self.name.lower()


def mode_name(mode: int) -> str:
    """A mode's label by its wire value; a value no mode has reads `none` (as in Rust)."""
    try:
        return Mode(mode).label
    except ValueError:
        return "none"


class Reason(IntEnum):
    """`Decision.reason`: why a reference has no ranking (`Mode.NONE`); 0 when ranked."""

    NONE = 0
    NO_PATHWAY = 1
    NO_SCENE = 2
    NOT_SCORED_FOR_CONFIG = 3

    @property
    def text(self) -> str:
        return _REASON_TEXT[self]


_REASON_TEXT = {
    Reason.NONE: "",
    Reason.NO_PATHWAY: "neither pathway scored it",
    Reason.NO_SCENE: "its recording's scene graph never came",
    Reason.NOT_SCORED_FOR_CONFIG: "the configuration's pathways did not score it",
}


class HealthState(IntEnum):
    """`StageHealth.state`."""

    STARTING = 0
    RUNNING = 1
    DEGRADED = 2
    STOPPING = 3


class Command(IntEnum):
    """`Control.command`."""

    RESTART = 0
    STOP = 1
    START = 2
    SETTINGS = 3
    STATUS = 4


class ReplyStatus(IntEnum):
    """`ControlReply.status`."""

    OK = 0
    ERROR = 1


# --- errors (named like poserefer_messages::DecodeError) -------------------------------------


class WireError(ValueError):
    """Bytes (or values) that are not a valid message. `variant` is the name of the Rust
    `DecodeError` variant; `field` the field it is about (empty for the size and header
    errors); `details()` every value the Rust variant carries."""

    variant = "WireError"
    _keys: Tuple[str, ...] = ()

    def __init__(self, message: str, field: str = "", **values):
        super().__init__(message)
        self.field = field
        for k, v in values.items():
            setattr(self, k, v)

    def details(self) -> dict:
        """The variant and its values, as the Rust tests render a `DecodeError`."""
        d = {"variant": self.variant}
        for k in self._keys:
            d[k] = getattr(self, k)
        return d


class Truncated(WireError):
    variant = "Truncated"
    _keys = ("type_name", "got", "want")

    def __init__(self, type_name: str, got: int, want: int):
        super().__init__(
            f"{type_name}: {got} bytes is too short, the message is {want} bytes",
            type_name=type_name, got=got, want=want,
        )


class TrailingBytes(WireError):
    variant = "TrailingBytes"
    _keys = ("type_name", "extra", "want")

    def __init__(self, type_name: str, extra: int, want: int):
        super().__init__(
            f"{type_name}: {extra} trailing bytes after the {want}-byte message",
            type_name=type_name, extra=extra, want=want,
        )


class Misaligned(WireError):
    """Only the Rust in-place view raises it; named here so every variant has a class."""

    variant = "Misaligned"
    _keys = ("addr", "align")

    def __init__(self, addr: int, align: int):
        super().__init__(
            f"buffer at address {addr:#x} is not aligned to {align} bytes for an in-place view",
            addr=addr, align=align,
        )


class Magic(WireError):
    variant = "Magic"
    _keys = ("value",)

    def __init__(self, value: int):
        super().__init__(f"bad magic {value:#010x} (not a PoseRefer message)", value=value)


class Version(WireError):
    variant = "Version"
    _keys = ("got", "want")

    def __init__(self, got: int, want: int = SCHEMA_VERSION):
        super().__init__(f"schema version {got}, this build reads version {want}", got=got, want=want)


class Kind(WireError):
    variant = "Kind"
    _keys = ("type_name", "got", "want")

    def __init__(self, type_name: str, got: int, want: int):
        super().__init__(
            f"message kind {got}, expected {want} ({type_name})",
            type_name=type_name, got=got, want=want,
        )


class Length(WireError):
    variant = "Length"
    _keys = ("field", "len", "cap")

    def __init__(self, field: str, len: int, cap: int):  # noqa: A002 (the Rust name)
        super().__init__(f"{field}: length {len} exceeds the capacity {cap}", field, len=len, cap=cap)


class Utf8(WireError):
    variant = "Utf8"
    _keys = ("field",)

    def __init__(self, field: str):
        super().__init__(f"{field}: not UTF-8", field)


class NonZeroPadding(WireError):
    variant = "NonZeroPadding"
    _keys = ("field",)

    def __init__(self, field: str):
        super().__init__(f"{field}: bytes past the length are not zero", field)


class NonFinite(WireError):
    variant = "NonFinite"
    _keys = ("field", "index")

    def __init__(self, field: str, index: int):
        super().__init__(f"{field}[{index}]: not a finite number", field, index=index)


class Range(WireError):
    variant = "Range"
    _keys = ("field", "value")

    def __init__(self, field: str, value: int):
        super().__init__(f"{field}: value {value} is out of range", field, value=value)


class Empty(WireError):
    variant = "Empty"
    _keys = ("field",)

    def __init__(self, field: str):
        super().__init__(f"{field}: must not be empty", field)


# --- reading ----------------------------------------------------------------------------------

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_I64 = struct.Struct("<q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_HEADER = struct.Struct("<IHHQQII")  # magic, version, kind, sequence, event_time_ns, source, reserved

_I64_MIN, _I64_MAX = -(1 << 63), (1 << 63) - 1


def _as_i64(x: float) -> int:
    """Rust's `x as i64` of a float: toward zero, saturating, NaN 0."""
    if math.isnan(x):
        return 0
    if x >= 9.223372036854775807e18:
        return _I64_MAX
    if x <= -9.223372036854775808e18:
        return _I64_MIN
    return int(x)


def _u32(b: bytes, at: int) -> int:
    return _U32.unpack_from(b, at)[0]


def _u64(b: bytes, at: int) -> int:
    return _U64.unpack_from(b, at)[0]


def _f32(b: bytes, at: int) -> float:
    return _F32.unpack_from(b, at)[0]


def _f32s(b: bytes, at: int, n: int) -> Tuple[float, ...]:
    return struct.unpack_from(f"<{n}f", b, at)


def _is_zero(b: bytes, start: int, end: int) -> bool:
    seg = b[start:end]
    return seg.count(0) == len(seg)


def _zero(b: bytes, start: int, end: int, field: str) -> None:
    if not _is_zero(b, start, end):
        raise NonZeroPadding(field)


def _count(field: str, n: int, cap: int) -> int:
    if n > cap:
        raise Length(field, n, cap)
    return n


def _finite(field: str, xs: Sequence[float]) -> None:
    for i, x in enumerate(xs):
        if not math.isfinite(x):
            raise NonFinite(field, i)


def _in_range(field: str, x: float, lo: float, hi: float) -> None:
    _finite(field, (x,))
    if not lo <= x <= hi:
        raise Range(field, _as_i64(x))


def _zero_u32(field: str, x: int) -> None:
    if x != 0:
        raise Range(field, x)


def _text(b: bytes, at: int, cap: int, field: str, nonempty: bool = False) -> str:
    """`Text<cap>::validate` (and `validate_nonempty`): length, UTF-8, zeros past it."""
    n = _u32(b, at)
    if n > cap:
        raise Length(field, n, cap)
    try:
        s = b[at + 4 : at + 4 + n].decode("utf-8")
    except UnicodeDecodeError:
        raise Utf8(field) from None
    if not _is_zero(b, at + 4 + n, at + 4 + cap):
        raise NonZeroPadding(field)
    if nonempty and n == 0:
        raise Empty(field)
    return s


def _bytes(data) -> bytes:
    return data if isinstance(data, bytes) else bytes(data)


def _check_size(cls: Type["Message"], b: bytes) -> None:
    want = cls.SIZE
    if len(b) < want:
        raise Truncated(cls.TYPE_NAME, len(b), want)
    if len(b) > want:
        raise TrailingBytes(cls.TYPE_NAME, len(b) - want, want)


def _header_of(cls: Type["Message"], b: bytes) -> "Header":
    """`Header::validate::<M>`: magic, version, kind, the reserved word."""
    magic, version, kind, sequence, event_time_ns, source, reserved = _HEADER.unpack_from(b, 0)
    if magic != MAGIC:
        raise Magic(magic)
    if version != SCHEMA_VERSION:
        raise Version(version, SCHEMA_VERSION)
    if kind != cls.KIND:
        raise Kind(cls.TYPE_NAME, kind, cls.KIND)
    if reserved != 0:
        raise Range("header.reserved", reserved)
    return Header(magic, version, kind, sequence, event_time_ns, source)


# --- writing ----------------------------------------------------------------------------------


def _put(buf: bytearray, st: struct.Struct, at: int, value, field: str) -> None:
    try:
        st.pack_into(buf, at, value)
    except (struct.error, TypeError):
        v = value if isinstance(value, int) else 0
        raise Range(field, max(_I64_MIN, min(_I64_MAX, v))) from None


def _put_f32(buf: bytearray, at: int, x: float, field: str, index: int = 0) -> None:
    try:
        _F32.pack_into(buf, at, x)
    except OverflowError:
        # Beyond binary32: Rust's `as f32` would make it infinite, which decoding refuses.
        _F32.pack_into(buf, at, math.copysign(math.inf, x))
    except (struct.error, TypeError):
        raise NonFinite(field, index) from None


_F32S: Dict[int, struct.Struct] = {}


def _put_f32s(buf: bytearray, at: int, xs: Sequence[float], field: str) -> None:
    st = _F32S.get(len(xs))
    if st is None:
        st = _F32S.setdefault(len(xs), struct.Struct(f"<{len(xs)}f"))
    try:
        st.pack_into(buf, at, *xs)
    except (OverflowError, struct.error, TypeError):
        # One by one, to say which (and to make an out-of-range one infinite, as Rust would).
        for i, x in enumerate(xs):
            _put_f32(buf, at + 4 * i, x, field, i)


def _put_text(buf: bytearray, at: int, cap: int, s: str, field: str) -> None:
    try:
        raw = s.encode("utf-8")
    except (UnicodeEncodeError, AttributeError):
        raise Utf8(field) from None
    if len(raw) > cap:
        raise Length(field, len(raw), cap)
    _U32.pack_into(buf, at, len(raw))
    buf[at + 4 : at + 4 + len(raw)] = raw


def _put_header(buf: bytearray, m: "Message") -> None:
    """Magic, version and the type's kind stamped; the writer's sequence, time and source."""
    h = m.header
    _HEADER.pack_into(buf, 0, MAGIC, SCHEMA_VERSION, m.KIND, 0, 0, 0, 0)
    _put(buf, _U64, 8, h.sequence, "header.sequence")
    _put(buf, _U64, 16, h.event_time_ns, "header.event_time_ns")
    _put(buf, _U32, 24, h.source, "header.source")


def _rows(field: str, rows, width: int) -> List[Sequence[float]]:
    out = []
    for r in rows:
        r = tuple(r)
        if len(r) != width:
            raise Length(field, len(r), width)
        out.append(r)
    return out


# --- the types ----------------------------------------------------------------------------------


@dataclass
class Header:
    """The common header (32 bytes). `encode` stamps magic, version and kind."""

    magic: int = MAGIC
    schema_version: int = SCHEMA_VERSION
    kind: int = 0
    sequence: int = 0
    event_time_ns: int = 0
    source: int = 0

    LAYOUT: ClassVar = [
        ("magic", 0, 4, "u32"), ("schema_version", 4, 2, "u16"), ("kind", 6, 2, "u16"),
        ("sequence", 8, 8, "u64"), ("event_time_ns", 16, 8, "u64"), ("source", 24, 4, "u32"),
        ("reserved", 28, 4, "u32"),
    ]


def decode_header(data) -> Header:
    """The header of any message (as Rust's `peek_kind`: its size, magic and version
    checked), to dispatch on `kind`."""
    b = _bytes(data)
    if len(b) < HEADER_SIZE:
        raise Truncated(HEADER_TYPE_NAME, len(b), HEADER_SIZE)
    magic, version, kind, sequence, event_time_ns, source, _ = _HEADER.unpack_from(b, 0)
    if magic != MAGIC:
        raise Magic(magic)
    if version != SCHEMA_VERSION:
        raise Version(version, SCHEMA_VERSION)
    return Header(magic, version, kind, sequence, event_time_ns, source)


def peek_kind(data) -> int:
    return decode_header(data).kind


class Message:
    """What every message type has: `KIND`, `TYPE_NAME` (the versioned name, which is also
    the iceoryx2 type name), `SIZE`, `LAYOUT` (field, offset, size, Rust type), `header`,
    `encode()` and `decode(bytes)`."""

    KIND: ClassVar[int]
    TYPE_NAME: ClassVar[str]
    SIZE: ClassVar[int]
    LAYOUT: ClassVar[list]
    header: Header

    def encode(self) -> bytes:
        buf = bytearray(self.SIZE)
        _put_header(buf, self)
        self._write(buf)
        b = bytes(buf)
        type(self).decode(b)  # every rule the Rust decoder applies
        return b

    @classmethod
    def decode(cls, data):
        b = _bytes(data)
        _check_size(cls, b)
        h = _header_of(cls, b)
        return cls._read(b, h)

    def _write(self, buf: bytearray) -> None:  # pragma: no cover - per type
        raise NotImplementedError

    @classmethod
    def _read(cls, b: bytes, h: Header):  # pragma: no cover - per type
        raise NotImplementedError


def _header() -> Header:
    return Header()


@dataclass
class PoseFrame(Message):
    """One body pose (776 bytes): `joints` holds 1..=55 (x, y, z) rows in metres."""

    header: Header = field(default_factory=_header)
    frame_index: int = 0
    frame_rate_mhz: int = 30000
    recording_id: str = ""
    joints: List[Tuple[float, float, float]] = field(default_factory=list)
    confidence: float = 1.0

    KIND: ClassVar[int] = MessageKind.POSE_FRAME
    TYPE_NAME: ClassVar[str] = "poserefer/PoseFrame/v1"
    SIZE: ClassVar[int] = 776
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("frame_index", 32, 8, "u64"), ("joint_count", 40, 4, "u32"),
        ("frame_rate_mhz", 44, 4, "u32"), ("recording_id", 48, 64, "IdText"),
        ("joints", 112, 660, "[[f32;3];MAX_JOINTS]"), ("confidence", 772, 4, "f32"),
    ]

    @property
    def joint_count(self) -> int:
        return len(self.joints)

    def _write(self, buf):
        joints = _rows("joints", self.joints, 3)
        n = len(joints)
        if n > MAX_JOINTS:
            raise Length("joint_count", n, MAX_JOINTS)
        _put(buf, _U64, 32, self.frame_index, "frame_index")
        _U32.pack_into(buf, 40, n)
        _put(buf, _U32, 44, self.frame_rate_mhz, "frame_rate_mhz")
        _put_text(buf, 48, ID_TEXT, self.recording_id, "recording_id")
        _put_f32s(buf, 112, [c for j in joints for c in j], "joints")
        _put_f32(buf, 772, self.confidence, "confidence")

    @classmethod
    def _read(cls, b, h):
        n = _count("joint_count", _u32(b, 40), MAX_JOINTS)
        if n == 0:
            raise Empty("joint_count")
        rate = _u32(b, 44)
        if not 1 <= rate <= 1_000_000:
            raise Range("frame_rate_mhz", rate)
        rec = _text(b, 48, ID_TEXT, "recording_id", nonempty=True)
        flat = _f32s(b, 112, 3 * n)
        _finite("joints", flat)
        _zero(b, 112 + 12 * n, 772, "joints")
        confidence = _f32(b, 772)
        _in_range("confidence", confidence, 0.0, 1.0)
        return cls(h, _u64(b, 32), rate, rec, [flat[i : i + 3] for i in range(0, 3 * n, 3)], confidence)


@dataclass
class SceneObject:
    """One object of a scene (120 bytes)."""

    id: str = ""
    category: str = ""
    centre: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    size: Tuple[float, float, float] = (0.0, 0.0, 0.0)

    SIZE: ClassVar[int] = 120
    LAYOUT: ClassVar = [
        ("id", 0, 64, "ObjectIdText"), ("category", 64, 32, "ShortText"),
        ("centre", 96, 12, "[f32;3]"), ("size", 108, 12, "[f32;3]"),
    ]


@dataclass
class SceneGraph(Message):
    """The objects of a room as one recording sees them (7848 bytes); latched."""

    header: Header = field(default_factory=_header)
    scene_id: str = ""
    recording_id: str = ""
    objects: List[SceneObject] = field(default_factory=list)

    KIND: ClassVar[int] = MessageKind.SCENE_GRAPH
    TYPE_NAME: ClassVar[str] = "poserefer/SceneGraph/v2"
    SIZE: ClassVar[int] = 7848
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("scene_id", 32, 64, "IdText"), ("recording_id", 96, 64, "IdText"),
        ("object_count", 160, 4, "u32"), ("reserved", 164, 4, "u32"),
        ("objects", 168, 7680, "[SceneObject;MAX_OBJECTS]"),
    ]

    def _write(self, buf):
        n = len(self.objects)
        if n > MAX_OBJECTS:
            raise Length("object_count", n, MAX_OBJECTS)
        _put_text(buf, 32, ID_TEXT, self.scene_id, "scene_id")
        _put_text(buf, 96, ID_TEXT, self.recording_id, "recording_id")
        _U32.pack_into(buf, 160, n)
        for i, o in enumerate(self.objects):
            at = 168 + 120 * i
            _put_text(buf, at, OBJECT_ID_TEXT, o.id, "objects.id")
            _put_text(buf, at + 64, SHORT_TEXT, o.category, "objects.category")
            _put_f32s(buf, at + 96, _rows("objects.centre", [o.centre], 3)[0], "objects.centre")
            _put_f32s(buf, at + 108, _rows("objects.size", [o.size], 3)[0], "objects.size")

    @classmethod
    def _read(cls, b, h):
        scene = _text(b, 32, ID_TEXT, "scene_id", nonempty=True)
        rec = _text(b, 96, ID_TEXT, "recording_id", nonempty=True)
        _zero_u32("reserved", _u32(b, 164))
        n = _count("object_count", _u32(b, 160), MAX_OBJECTS)
        objects: List[SceneObject] = []
        for i in range(n):
            at = 168 + 120 * i
            oid = _text(b, at, OBJECT_ID_TEXT, "objects.id", nonempty=True)
            category = _text(b, at + 64, SHORT_TEXT, "objects.category", nonempty=True)
            centre = _f32s(b, at + 96, 3)
            size = _f32s(b, at + 108, 3)
            _finite("objects.centre", centre)
            _finite("objects.size", size)
            if any(s < 0.0 for s in size):
                raise Range("objects.size", i)
            if any(p.id == oid for p in objects):
                raise Range("objects.id (duplicate)", i)
            objects.append(SceneObject(oid, category, centre, size))
        for i in range(n, MAX_OBJECTS):
            at = 168 + 120 * i
            _zero(b, at, at + 64, "objects")
            _zero(b, at + 64, at + 96, "objects")
            _zero(b, at + 96, at + 120, "objects")
        return cls(h, scene, rec, objects)


@dataclass
class WordTiming:
    """When one word of the utterance was spoken (16 bytes): its byte range in the
    utterance, and seconds from the start of the recording."""

    start_byte: int = 0
    end_byte: int = 0
    start_s: float = 0.0
    end_s: float = 0.0

    SIZE: ClassVar[int] = 16
    LAYOUT: ClassVar = [
        ("start_byte", 0, 4, "u32"), ("end_byte", 4, 4, "u32"), ("start_s", 8, 4, "f32"),
        ("end_s", 12, 4, "f32"),
    ]


def _char_boundary(text: bytes, i: int) -> bool:
    return i == 0 or i == len(text) or (i < len(text) and (text[i] & 0xC0) != 0x80)


@dataclass
class ReferenceCue(Message):
    """One reference to resolve (4544 bytes): the utterance, its referring phrase (schema 3),
    the phrase window, the gesture's hold frame (-1: none) and word timings."""

    header: Header = field(default_factory=_header)
    reference_id: str = ""
    recording_id: str = ""
    hold_frame: int = -1
    phrase_start_s: float = 0.0
    phrase_end_s: float = 0.0
    utterance: str = ""
    phrase: str = ""
    words: List[WordTiming] = field(default_factory=list)

    KIND: ClassVar[int] = MessageKind.REFERENCE_CUE
    TYPE_NAME: ClassVar[str] = "poserefer/ReferenceCue/v2"
    SIZE: ClassVar[int] = 4544
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("reference_id", 32, 64, "IdText"),
        ("recording_id", 96, 64, "IdText"), ("hold_frame", 160, 8, "i64"),
        ("phrase_start_s", 168, 8, "f64"), ("phrase_end_s", 176, 8, "f64"),
        ("word_count", 184, 4, "u32"), ("reserved", 188, 4, "u32"),
        ("utterance", 192, 2048, "UtteranceText"), ("phrase", 2240, 256, "PhraseText"),
        ("words", 2496, 2048, "[WordTiming;MAX_WORDS]"),
    ]

    def _write(self, buf):
        n = len(self.words)
        if n > MAX_WORDS:
            raise Length("word_count", n, MAX_WORDS)
        _put_text(buf, 32, ID_TEXT, self.reference_id, "reference_id")
        _put_text(buf, 96, ID_TEXT, self.recording_id, "recording_id")
        _put(buf, _I64, 160, self.hold_frame, "hold_frame")
        for at, x, name in ((168, self.phrase_start_s, "phrase_start_s"), (176, self.phrase_end_s, "phrase_end_s")):
            try:
                _F64.pack_into(buf, at, x)
            except (struct.error, TypeError):
                raise NonFinite(name, 0) from None
        _U32.pack_into(buf, 184, n)
        _put_text(buf, 192, UTTERANCE_TEXT, self.utterance, "utterance")
        _put_text(buf, 2240, PHRASE_TEXT, self.phrase, "phrase")
        for i, w in enumerate(self.words):
            at = 2496 + 16 * i
            _put(buf, _U32, at, w.start_byte, "words.byte range")
            _put(buf, _U32, at + 4, w.end_byte, "words.byte range")
            _put_f32s(buf, at + 8, (w.start_s, w.end_s), "words.start_s")

    @classmethod
    def _read(cls, b, h):
        ref = _text(b, 32, ID_TEXT, "reference_id", nonempty=True)
        rec = _text(b, 96, ID_TEXT, "recording_id", nonempty=True)
        hold = _I64.unpack_from(b, 160)[0]
        if hold < -1:
            raise Range("hold_frame", hold)
        start = _F64.unpack_from(b, 168)[0]
        end = _F64.unpack_from(b, 176)[0]
        for name, x in (("phrase_start_s", start), ("phrase_end_s", end)):
            if not math.isfinite(x):
                raise NonFinite(name, 0)
        if start > end:
            raise Range("phrase_end_s", _as_i64(end))
        _zero_u32("reserved", _u32(b, 188))
        utterance = _text(b, 192, UTTERANCE_TEXT, "utterance", nonempty=True)
        phrase = _text(b, 2240, PHRASE_TEXT, "phrase")
        n = _count("word_count", _u32(b, 184), MAX_WORDS)
        text = b[196 : 196 + _u32(b, 192)]
        words = []
        for i in range(n):
            at = 2496 + 16 * i
            sb, eb = _U32.unpack_from(b, at)[0], _U32.unpack_from(b, at + 4)[0]
            if sb > eb or eb > len(text) or not _char_boundary(text, sb) or not _char_boundary(text, eb):
                raise Range("words.byte range", i)
            ws, we = _f32s(b, at + 8, 2)
            _finite("words.start_s", (ws, we))
            if ws > we:
                raise Range("words.end_s", i)
            words.append(WordTiming(sb, eb, ws, we))
        _zero(b, 2496 + 16 * n, 4544, "words")
        return cls(h, ref, rec, hold, start, end, utterance, phrase, words)

    @property
    def hold(self):
        """The hold frame, or None."""
        return self.hold_frame if self.hold_frame >= 0 else None


@dataclass
class GroundTruth(Message):
    """The annotated target of a reference, for scoring only (224 bytes)."""

    header: Header = field(default_factory=_header)
    reference_id: str = ""
    recording_id: str = ""
    target_object_id: str = ""

    KIND: ClassVar[int] = MessageKind.GROUND_TRUTH
    TYPE_NAME: ClassVar[str] = "poserefer/GroundTruth/v2"
    SIZE: ClassVar[int] = 224
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("reference_id", 32, 64, "IdText"),
        ("recording_id", 96, 64, "IdText"), ("target_object_id", 160, 64, "ObjectIdText"),
    ]

    def _write(self, buf):
        _put_text(buf, 32, ID_TEXT, self.reference_id, "reference_id")
        _put_text(buf, 96, ID_TEXT, self.recording_id, "recording_id")
        _put_text(buf, 160, OBJECT_ID_TEXT, self.target_object_id, "target_object_id")

    @classmethod
    def _read(cls, b, h):
        ref = _text(b, 32, ID_TEXT, "reference_id", nonempty=True)
        rec = _text(b, 96, ID_TEXT, "recording_id", nonempty=True)
        target = _text(b, 160, OBJECT_ID_TEXT, "target_object_id", nonempty=True)
        return cls(h, ref, rec, target)


def _write_configs(buf, at: int, configs: Sequence[str]) -> int:
    if len(configs) > MAX_CONFIGS:
        raise Length("config_count", len(configs), MAX_CONFIGS)
    for i, c in enumerate(configs):
        _put_text(buf, at + 32 * i, SHORT_TEXT, c, "configs")
    return len(configs)


def _read_configs(b: bytes, at: int, n: int) -> List[str]:
    """`check_configs`: the used names non-empty and unique, the rest empty."""
    out: List[str] = []
    for i in range(n):
        c = _text(b, at + 32 * i, SHORT_TEXT, "configs", nonempty=True)
        if c in out:
            raise Range("configs (duplicate)", i)
        out.append(c)
    for i in range(n, MAX_CONFIGS):
        _zero(b, at + 32 * i, at + 32 * i + 32, "configs")
    return out


def _write_scores(buf, at: int, scores, configs: int, objects: int) -> None:
    rows = _rows("scores", scores, objects)
    if len(rows) != configs:
        raise Length("scores", len(rows), configs)
    for c, row in enumerate(rows):
        _put_f32s(buf, at + 256 * c, row, "scores")


def _read_scores(b: bytes, at: int, configs: int, objects: int) -> List[List[float]]:
    """`check_scores`: the used rows' used entries finite, every other one +0.0."""
    out = []
    for c in range(MAX_CONFIGS):
        row_at = at + 256 * c
        if c < configs:
            row = _f32s(b, row_at, objects)
            _finite("scores", row)
            _zero(b, row_at + 4 * objects, row_at + 256, "scores")
            out.append(list(row))
        else:
            _zero(b, row_at, row_at + 256, "scores")
    return out


@dataclass
class PoseScores(Message):
    """The pose pathway's output for one reference (5168 bytes): 6 affordance features per
    object (`features`, `object_count` rows) and a score per object for every configuration
    served (`scores[c][o]`, a row of `object_count` per name in `configs`)."""

    header: Header = field(default_factory=_header)
    reference_id: str = ""
    bundle_id: str = ""
    object_count: int = 0
    configs: List[str] = field(default_factory=list)
    features: List[List[float]] = field(default_factory=list)
    scores: List[List[float]] = field(default_factory=list)

    KIND: ClassVar[int] = MessageKind.POSE_SCORES
    TYPE_NAME: ClassVar[str] = "poserefer/PoseScores/v1"
    SIZE: ClassVar[int] = 5168
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("reference_id", 32, 64, "IdText"),
        ("bundle_id", 96, 72, "BundleText"), ("object_count", 168, 4, "u32"),
        ("config_count", 172, 4, "u32"), ("configs", 176, 384, "[ShortText;MAX_CONFIGS]"),
        ("features", 560, 1536, "[[f32;AFFORDANCE_FEATURES];MAX_OBJECTS]"),
        ("scores", 2096, 3072, "[[f32;MAX_OBJECTS];MAX_CONFIGS]"),
    ]

    def _write(self, buf):
        n = self.object_count
        _put(buf, _U32, 168, n, "object_count")
        if n > MAX_OBJECTS:
            raise Length("object_count", n, MAX_OBJECTS)
        _put_text(buf, 32, ID_TEXT, self.reference_id, "reference_id")
        _put_text(buf, 96, BUNDLE_TEXT, self.bundle_id, "bundle_id")
        c = _write_configs(buf, 176, self.configs)
        _U32.pack_into(buf, 172, c)
        feats = _rows("features", self.features, AFFORDANCE_FEATURES)
        if len(feats) != n:
            raise Length("features", len(feats), n)
        _put_f32s(buf, 560, [x for r in feats for x in r], "features")
        _write_scores(buf, 2096, self.scores, c, n)

    @classmethod
    def _read(cls, b, h):
        ref = _text(b, 32, ID_TEXT, "reference_id", nonempty=True)
        bundle = _text(b, 96, BUNDLE_TEXT, "bundle_id", nonempty=True)
        n = _count("object_count", _u32(b, 168), MAX_OBJECTS)
        c = _count("config_count", _u32(b, 172), MAX_CONFIGS)
        configs = _read_configs(b, 176, c)
        flat = _f32s(b, 560, AFFORDANCE_FEATURES * n)
        _finite("features", flat)
        _zero(b, 560 + 4 * AFFORDANCE_FEATURES * n, 2096, "features")
        scores = _read_scores(b, 2096, c, n)
        features = [list(flat[i : i + AFFORDANCE_FEATURES]) for i in range(0, len(flat), AFFORDANCE_FEATURES)]
        return cls(h, ref, bundle, n, configs, features, scores)


@dataclass
class TextScores(Message):
    """The text pathway's output for one reference (3632 bytes): `scores[c][o]`."""

    header: Header = field(default_factory=_header)
    reference_id: str = ""
    bundle_id: str = ""
    object_count: int = 0
    configs: List[str] = field(default_factory=list)
    scores: List[List[float]] = field(default_factory=list)

    KIND: ClassVar[int] = MessageKind.TEXT_SCORES
    TYPE_NAME: ClassVar[str] = "poserefer/TextScores/v1"
    SIZE: ClassVar[int] = 3632
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("reference_id", 32, 64, "IdText"),
        ("bundle_id", 96, 72, "BundleText"), ("object_count", 168, 4, "u32"),
        ("config_count", 172, 4, "u32"), ("configs", 176, 384, "[ShortText;MAX_CONFIGS]"),
        ("scores", 560, 3072, "[[f32;MAX_OBJECTS];MAX_CONFIGS]"),
    ]

    def _write(self, buf):
        n = self.object_count
        _put(buf, _U32, 168, n, "object_count")
        if n > MAX_OBJECTS:
            raise Length("object_count", n, MAX_OBJECTS)
        _put_text(buf, 32, ID_TEXT, self.reference_id, "reference_id")
        _put_text(buf, 96, BUNDLE_TEXT, self.bundle_id, "bundle_id")
        c = _write_configs(buf, 176, self.configs)
        _U32.pack_into(buf, 172, c)
        _write_scores(buf, 560, self.scores, c, n)

    @classmethod
    def _read(cls, b, h):
        ref = _text(b, 32, ID_TEXT, "reference_id", nonempty=True)
        bundle = _text(b, 96, BUNDLE_TEXT, "bundle_id", nonempty=True)
        n = _count("object_count", _u32(b, 168), MAX_OBJECTS)
        c = _count("config_count", _u32(b, 172), MAX_CONFIGS)
        configs = _read_configs(b, 176, c)
        scores = _read_scores(b, 560, c, n)
        return cls(h, ref, bundle, n, configs, scores)


@dataclass
class Decision(Message):
    """Fusion's answer for one reference (4888 bytes): objects ranked best first, as three
    lists of one entry per ranked object (indices into the scene, ids, fused scores)."""

    header: Header = field(default_factory=_header)
    reference_id: str = ""
    recording_id: str = ""
    bundle_id: str = ""
    config: str = ""
    mode: int = Mode.FUSED
    confidence: float = 0.0
    reason: int = Reason.NONE
    ranked_indices: List[int] = field(default_factory=list)
    ranked_ids: List[str] = field(default_factory=list)
    ranked_scores: List[float] = field(default_factory=list)

    KIND: ClassVar[int] = MessageKind.DECISION
    TYPE_NAME: ClassVar[str] = "poserefer/Decision/v2"
    SIZE: ClassVar[int] = 4888
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("reference_id", 32, 64, "IdText"),
        ("recording_id", 96, 64, "IdText"), ("bundle_id", 160, 72, "BundleText"),
        ("config", 232, 32, "ShortText"), ("mode", 264, 4, "u32"), ("ranked_count", 268, 4, "u32"),
        ("confidence", 272, 4, "f32"), ("reason", 276, 4, "u32"),
        ("ranked_indices", 280, 256, "[u32;MAX_OBJECTS]"),
        ("ranked_ids", 536, 4096, "[ObjectIdText;MAX_OBJECTS]"),
        ("ranked_scores", 4632, 256, "[f32;MAX_OBJECTS]"),
    ]

    @property
    def ranked_count(self) -> int:
        return len(self.ranked_indices)

    @property
    def mode_name(self) -> str:
        return mode_name(self.mode)

    def _write(self, buf):
        n = len(self.ranked_indices)
        if len(self.ranked_ids) != n or len(self.ranked_scores) != n:
            raise Length("ranked_count", max(len(self.ranked_ids), len(self.ranked_scores)), n)
        if n > MAX_OBJECTS:
            raise Length("ranked_count", n, MAX_OBJECTS)
        _put_text(buf, 32, ID_TEXT, self.reference_id, "reference_id")
        _put_text(buf, 96, ID_TEXT, self.recording_id, "recording_id")
        _put_text(buf, 160, BUNDLE_TEXT, self.bundle_id, "bundle_id")
        _put_text(buf, 232, SHORT_TEXT, self.config, "config")
        _put(buf, _U32, 264, self.mode, "mode")
        _U32.pack_into(buf, 268, n)
        _put_f32(buf, 272, self.confidence, "confidence")
        _put(buf, _U32, 276, self.reason, "reason")
        for k in range(n):
            _put(buf, _U32, 280 + 4 * k, self.ranked_indices[k], "ranked_indices")
            _put_text(buf, 536 + 64 * k, OBJECT_ID_TEXT, self.ranked_ids[k], "ranked_ids")
        _put_f32s(buf, 4632, self.ranked_scores, "ranked_scores")

    @classmethod
    def _read(cls, b, h):
        ref = _text(b, 32, ID_TEXT, "reference_id", nonempty=True)
        rec = _text(b, 96, ID_TEXT, "recording_id", nonempty=True)
        bundle = _text(b, 160, BUNDLE_TEXT, "bundle_id")
        config = _text(b, 232, SHORT_TEXT, "config")
        mode = _u32(b, 264)
        if mode > Mode.NONE:
            raise Range("mode", mode)
        n = _count("ranked_count", _u32(b, 268), MAX_OBJECTS)
        confidence = _f32(b, 272)
        _in_range("confidence", confidence, 0.0, 1.0)
        reason = _u32(b, 276)
        unranked = mode == Mode.NONE
        if reason > Reason.NOT_SCORED_FOR_CONFIG or unranked != (reason != Reason.NONE):
            raise Range("reason", reason)
        if unranked and n != 0:
            raise Range("ranked_count", n)
        indices = struct.unpack_from(f"<{n}I", b, 280)
        seen = set()
        for i in indices:
            if i >= MAX_OBJECTS or i in seen:
                raise Range("ranked_indices", i)
            seen.add(i)
        if not _is_zero(b, 280 + 4 * n, 536):
            raise NonZeroPadding("ranked_indices")
        ids = [_text(b, 536 + 64 * k, OBJECT_ID_TEXT, "ranked_ids") for k in range(n)]
        _zero(b, 536 + 64 * n, 4632, "ranked_ids")
        scores = _f32s(b, 4632, n)
        _finite("ranked_scores", scores)
        _zero(b, 4632 + 4 * n, 4888, "ranked_scores")
        return cls(h, ref, rec, bundle, config, Mode(mode), confidence, Reason(reason), list(indices), ids,
                   list(scores))


@dataclass
class EndOfRecording(Message):
    """The end of a recording (112 bytes): the header's event time is the watermark;
    `frame_count` items were sent for it, each with a header sequence below
    `next_sequence`."""

    header: Header = field(default_factory=_header)
    recording_id: str = ""
    frame_count: int = 0
    next_sequence: int = 0

    KIND: ClassVar[int] = MessageKind.END_OF_RECORDING
    TYPE_NAME: ClassVar[str] = "poserefer/EndOfRecording/v2"
    SIZE: ClassVar[int] = 112
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("recording_id", 32, 64, "IdText"),
        ("frame_count", 96, 8, "u64"), ("next_sequence", 104, 8, "u64"),
    ]

    def _write(self, buf):
        _put_text(buf, 32, ID_TEXT, self.recording_id, "recording_id")
        _put(buf, _U64, 96, self.frame_count, "frame_count")
        _put(buf, _U64, 104, self.next_sequence, "next_sequence")

    @classmethod
    def _read(cls, b, h):
        rec = _text(b, 32, ID_TEXT, "recording_id", nonempty=True)
        return cls(h, rec, _u64(b, 96), _u64(b, 104))


@dataclass
class StageHealth(Message):
    """A stage's state (208 bytes), published on change and as a heartbeat."""

    header: Header = field(default_factory=_header)
    stage: str = ""
    state: int = HealthState.RUNNING
    pid: int = 0
    uptime_ns: int = 0
    status: str = ""

    KIND: ClassVar[int] = MessageKind.STAGE_HEALTH
    TYPE_NAME: ClassVar[str] = "poserefer/StageHealth/v1"
    SIZE: ClassVar[int] = 208
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("stage", 32, 32, "ShortText"), ("state", 64, 4, "u32"),
        ("pid", 68, 4, "u32"), ("uptime_ns", 72, 8, "u64"), ("status", 80, 128, "StatusText"),
    ]

    def _write(self, buf):
        _put_text(buf, 32, SHORT_TEXT, self.stage, "stage")
        _put(buf, _U32, 64, self.state, "state")
        _put(buf, _U32, 68, self.pid, "pid")
        _put(buf, _U64, 72, self.uptime_ns, "uptime_ns")
        _put_text(buf, 80, STATUS_TEXT, self.status, "status")

    @classmethod
    def _read(cls, b, h):
        stage = _text(b, 32, SHORT_TEXT, "stage", nonempty=True)
        state = _u32(b, 64)
        if state > HealthState.STOPPING:
            raise Range("state", state)
        status = _text(b, 80, STATUS_TEXT, "status")
        return cls(h, stage, HealthState(state), _u32(b, 68), _u64(b, 72), status)


@dataclass
class StageMetrics(Message):
    """A stage's counters and latency since it started (112 bytes)."""

    header: Header = field(default_factory=_header)
    stage: str = ""
    messages_in: int = 0
    messages_out: int = 0
    decode_errors: int = 0
    dropped: int = 0
    latency_p50_us: float = 0.0
    latency_p99_us: float = 0.0
    busy_fraction: float = 0.0

    KIND: ClassVar[int] = MessageKind.STAGE_METRICS
    TYPE_NAME: ClassVar[str] = "poserefer/StageMetrics/v1"
    SIZE: ClassVar[int] = 112
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("stage", 32, 32, "ShortText"), ("messages_in", 64, 8, "u64"),
        ("messages_out", 72, 8, "u64"), ("decode_errors", 80, 8, "u64"), ("dropped", 88, 8, "u64"),
        ("latency_p50_us", 96, 4, "f32"), ("latency_p99_us", 100, 4, "f32"),
        ("busy_fraction", 104, 4, "f32"), ("reserved", 108, 4, "u32"),
    ]

    def _write(self, buf):
        _put_text(buf, 32, SHORT_TEXT, self.stage, "stage")
        for i, (name, v) in enumerate((("messages_in", self.messages_in), ("messages_out", self.messages_out),
                                       ("decode_errors", self.decode_errors), ("dropped", self.dropped))):
            _put(buf, _U64, 64 + 8 * i, v, name)
        _put_f32s(buf, 96, (self.latency_p50_us, self.latency_p99_us), "latency")
        _put_f32(buf, 104, self.busy_fraction, "busy_fraction")

    @classmethod
    def _read(cls, b, h):
        stage = _text(b, 32, SHORT_TEXT, "stage", nonempty=True)
        p50, p99 = _f32s(b, 96, 2)
        _finite("latency", (p50, p99))
        if p50 < 0.0 or p99 < 0.0:
            raise Range("latency", -1)
        busy = _f32(b, 104)
        _in_range("busy_fraction", busy, 0.0, 1.0)
        _zero_u32("reserved", _u32(b, 108))
        return cls(h, stage, _u64(b, 64), _u64(b, 72), _u64(b, 80), _u64(b, 88), p50, p99, busy)


@dataclass
class Control(Message):
    """A command to a pipeline's launcher (`poserefer ctl`), 1104 bytes."""

    header: Header = field(default_factory=_header)
    request_id: int = 0
    command: int = Command.STATUS
    stage: str = ""
    args: str = ""

    KIND: ClassVar[int] = MessageKind.CONTROL
    TYPE_NAME: ClassVar[str] = "poserefer/Control/v1"
    SIZE: ClassVar[int] = 1104
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("request_id", 32, 8, "u64"), ("command", 40, 4, "u32"),
        ("reserved", 44, 4, "u32"), ("stage", 48, 32, "ShortText"), ("args", 80, 1024, "ArgsText"),
    ]

    def _write(self, buf):
        _put(buf, _U64, 32, self.request_id, "request_id")
        _put(buf, _U32, 40, self.command, "command")
        _put_text(buf, 48, SHORT_TEXT, self.stage, "stage")
        _put_text(buf, 80, ARGS_TEXT, self.args, "args")

    @classmethod
    def _read(cls, b, h):
        command = _u32(b, 40)
        if command > Command.STATUS:
            raise Range("command", command)
        _zero_u32("reserved", _u32(b, 44))
        stage = _text(b, 48, SHORT_TEXT, "stage")
        if command != Command.STATUS and stage == "":
            raise Empty("stage")
        args = _text(b, 80, ARGS_TEXT, "args")
        return cls(h, _u64(b, 32), Command(command), stage, args)


@dataclass
class ControlReply(Message):
    """The launcher's answer to a `Control` (2064 bytes)."""

    header: Header = field(default_factory=_header)
    request_id: int = 0
    status: int = ReplyStatus.OK
    text: str = ""

    KIND: ClassVar[int] = MessageKind.CONTROL_REPLY
    TYPE_NAME: ClassVar[str] = "poserefer/ControlReply/v1"
    SIZE: ClassVar[int] = 2064
    LAYOUT: ClassVar = [
        ("header", 0, 32, "Header"), ("request_id", 32, 8, "u64"), ("status", 40, 4, "u32"),
        ("reserved", 44, 4, "u32"), ("text", 48, 2016, "StatusLongText"),
    ]

    def _write(self, buf):
        _put(buf, _U64, 32, self.request_id, "request_id")
        _put(buf, _U32, 40, self.status, "status")
        _put_text(buf, 48, STATUS_LONG_TEXT, self.text, "text")

    @classmethod
    def _read(cls, b, h):
        status = _u32(b, 40)
        if status > ReplyStatus.ERROR:
            raise Range("status", status)
        _zero_u32("reserved", _u32(b, 44))
        text = _text(b, 48, STATUS_LONG_TEXT, "text")
        return cls(h, _u64(b, 32), ReplyStatus(status), text)


MESSAGES: Tuple[Type[Message], ...] = (
    PoseFrame, SceneGraph, ReferenceCue, GroundTruth, PoseScores, TextScores, Decision,
    EndOfRecording, StageHealth, StageMetrics, Control, ControlReply,
)
BY_KIND: Dict[int, Type[Message]] = {m.KIND: m for m in MESSAGES}
BY_TYPE_NAME: Dict[str, Type[Message]] = {m.TYPE_NAME: m for m in MESSAGES}
BY_NAME: Dict[str, Type[Message]] = {m.__name__: m for m in MESSAGES}


def decode(data) -> Message:
    """Any message, by the kind in its header: the header's size, magic and version are
    checked first (as `decode_header`), then the type's own decoder runs. A kind no type has
    raises `Kind` (want 0: no type expected one)."""
    b = _bytes(data)
    h = decode_header(b)
    cls = BY_KIND.get(h.kind)
    if cls is None:
        raise Kind("", h.kind, 0)
    return cls.decode(b)


__all__ = [
    "MAGIC", "SCHEMA_VERSION", "HEADER_TYPE_NAME", "HEADER_SIZE", "MAX_JOINTS", "MAX_OBJECTS",
    "MAX_CONFIGS", "MAX_WORDS", "AFFORDANCE_FEATURES", "END_OF_STREAM", "MessageKind", "Mode",
    "mode_name", "Reason", "HealthState", "Command", "ReplyStatus", "WireError", "Truncated",
    "TrailingBytes", "Misaligned", "Magic", "Version", "Kind", "Length", "Utf8", "NonZeroPadding",
    "NonFinite", "Range", "Empty", "Header", "Message", "PoseFrame", "SceneObject", "SceneGraph",
    "WordTiming", "ReferenceCue", "GroundTruth", "PoseScores", "TextScores", "Decision",
    "EndOfRecording", "StageHealth", "StageMetrics", "Control", "ControlReply", "MESSAGES",
    "BY_KIND", "BY_TYPE_NAME", "BY_NAME", "decode", "decode_header", "peek_kind",
]
