"""PoseRefer wire format (schema version 1) in plain Python: the common header, PoseFrame and
Decision, read and written with the standard `struct` module.

This follows `messages/LAYOUT.md` byte for byte and validates like the Rust decoder
(`poserefer_messages::decode`): size first (`Truncated`, `TrailingBytes`), then the header
(`Magic`, `Version`, `Kind`, reserved word), then every length, text, float and choice of the
body, in the same order, raising a `WireError` subclass named like the Rust `DecodeError`
variant. No third-party package is needed; numpy users can wrap the same offsets in a dtype.

    import poserefer_wire as w
    b = w.encode_pose_frame(w.PoseFrame(sequence=0, event_time_ns=0, frame_index=0,
                                        recording_id="cam-0", joints=[(0.0, 1.0, 2.0)]))
    f = w.decode_pose_frame(b)
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import List, Sequence, Tuple

MAGIC = 0x46455250  # b"PREF" read as a little-endian u32
SCHEMA_VERSION = 2

KIND_POSE_FRAME = 1
KIND_SCENE_GRAPH = 2
KIND_REFERENCE_CUE = 3
KIND_GROUND_TRUTH = 4
KIND_POSE_SCORES = 5
KIND_TEXT_SCORES = 6
KIND_DECISION = 7
KIND_END_OF_RECORDING = 8
KIND_STAGE_HEALTH = 9
KIND_STAGE_METRICS = 10

MAX_JOINTS = 55
MAX_OBJECTS = 64

MODE_FUSED = 0
MODE_POSE_ONLY = 1
MODE_TEXT_ONLY = 2
MODE_NONE = 3  # nothing could score it: no ranking, `reason` says why
REASON_MAX = 3  # reasons: 1 no pathway scored it, 2 no scene graph, 3 not scored for the configuration

POSE_FRAME_TYPE_NAME = "poserefer/PoseFrame/v1"
DECISION_TYPE_NAME = "poserefer/Decision/v2"
HEADER_TYPE_NAME = "poserefer/Header/v1"

# Text<N> is a u32 length and N bytes; these are the N of each text type.
SHORT_TEXT = 28
ID_TEXT = 60
OBJECT_ID_TEXT = 60
BUNDLE_TEXT = 68

# --- layouts (offsets as in LAYOUT.md) --------------------------------------------------------

HEADER = struct.Struct("<IHHQQII")  # magic, version, kind, sequence, event_time_ns, source, reserved
assert HEADER.size == 32

# header | frame_index joint_count frame_rate_mhz | recording_id | joints | confidence
POSE_FRAME = struct.Struct("<IHHQQII" "QII" "I60s" f"{3 * MAX_JOINTS}f" "f")
assert POSE_FRAME.size == 776
POSE_JOINTS_OFFSET = 112
POSE_CONFIDENCE_OFFSET = 772

# header | reference_id recording_id bundle_id config | mode ranked_count confidence reason
# | ranked_indices | ranked_ids | ranked_scores
DECISION = struct.Struct(
    "<IHHQQII"
    "I60s" "I60s" "I68s" "I28s"
    "IIfI"
    f"{MAX_OBJECTS}I"
    + "I60s" * MAX_OBJECTS
    + f"{MAX_OBJECTS}f"
)
assert DECISION.size == 4888
DECISION_INDICES_OFFSET = 280
DECISION_IDS_OFFSET = 536
DECISION_SCORES_OFFSET = 4632


# --- errors (named like poserefer_messages::DecodeError) -------------------------------------


class WireError(ValueError):
    """Bytes that are not a valid message. `kind` is the Rust DecodeError variant's name."""

    kind = "WireError"

    def __init__(self, message: str, field: str = ""):
        super().__init__(message)
        self.field = field


class Truncated(WireError):
    kind = "Truncated"


class TrailingBytes(WireError):
    kind = "TrailingBytes"


class Magic(WireError):
    kind = "Magic"


class Version(WireError):
    kind = "Version"


class Kind(WireError):
    kind = "Kind"


class Length(WireError):
    kind = "Length"


class Utf8(WireError):
    kind = "Utf8"


class NonZeroPadding(WireError):
    kind = "NonZeroPadding"


class NonFinite(WireError):
    kind = "NonFinite"


class Range(WireError):
    kind = "Range"


class Empty(WireError):
    kind = "Empty"


# --- values ----------------------------------------------------------------------------------


@dataclass
class Header:
    magic: int = MAGIC
    schema_version: int = SCHEMA_VERSION
    kind: int = 0
    sequence: int = 0
    event_time_ns: int = 0
    source: int = 0
    reserved: int = 0


@dataclass
class PoseFrame:
    """One body pose. `joints` holds `joint_count` (x, y, z) rows in metres (1..=55 of them)."""

    sequence: int = 0
    event_time_ns: int = 0
    source: int = 0
    frame_index: int = 0
    frame_rate_mhz: int = 30000
    recording_id: str = ""
    joints: List[Tuple[float, float, float]] = field(default_factory=list)
    confidence: float = 1.0

    @property
    def joint_count(self) -> int:
        return len(self.joints)


@dataclass
class Decision:
    """Fusion's answer for one reference: objects ranked best first."""

    sequence: int = 0
    event_time_ns: int = 0
    source: int = 0
    reference_id: str = ""
    recording_id: str = ""
    bundle_id: str = ""
    config: str = ""
    mode: int = MODE_FUSED
    reason: int = 0
    confidence: float = 0.0
    ranked_indices: List[int] = field(default_factory=list)
    ranked_ids: List[str] = field(default_factory=list)
    ranked_scores: List[float] = field(default_factory=list)


# --- checks ----------------------------------------------------------------------------------


def _check_size(b: bytes, want: int, type_name: str) -> None:
    if len(b) < want:
        raise Truncated(f"{type_name}: {len(b)} bytes is too short, the message is {want} bytes")
    if len(b) > want:
        raise TrailingBytes(
            f"{type_name}: {len(b) - want} trailing bytes after the {want}-byte message"
        )


def _check_header(h: Header, kind: int, type_name: str) -> None:
    if h.magic != MAGIC:
        raise Magic(f"bad magic {h.magic:#010x} (not a PoseRefer message)")
    if h.schema_version != SCHEMA_VERSION:
        raise Version(f"schema version {h.schema_version}, this reader reads {SCHEMA_VERSION}")
    if h.kind != kind:
        raise Kind(f"message kind {h.kind}, expected {kind} ({type_name})")
    if h.reserved != 0:
        raise Range(f"header.reserved: value {h.reserved} is out of range", "header.reserved")


def _count(name: str, n: int, cap: int) -> int:
    if n > cap:
        raise Length(f"{name}: length {n} exceeds the capacity {cap}", name)
    return n


def _text(name: str, length: int, raw: bytes, cap: int, nonempty: bool) -> str:
    if length > cap:
        raise Length(f"{name}: length {length} exceeds the capacity {cap}", name)
    try:
        s = raw[:length].decode("utf-8")
    except UnicodeDecodeError as e:
        raise Utf8(f"{name}: not UTF-8", name) from e
    if any(raw[length:]):
        raise NonZeroPadding(f"{name}: bytes past the length are not zero", name)
    if nonempty and length == 0:
        raise Empty(f"{name}: must not be empty", name)
    return s


def _finite(name: str, xs: Sequence[float]) -> None:
    for i, x in enumerate(xs):
        if not math.isfinite(x):
            raise NonFinite(f"{name}[{i}]: not a finite number", name)


def _in_range(name: str, x: float, lo: float, hi: float) -> None:
    _finite(name, [x])
    if not lo <= x <= hi:
        raise Range(f"{name}: value {x} is out of range", name)


def _zero_bytes(name: str, raw: bytes) -> None:
    if any(raw):
        raise NonZeroPadding(f"{name}: bytes past the length are not zero", name)


def _text_field(s: str, cap: int, name: str) -> Tuple[int, bytes]:
    b = s.encode("utf-8")
    if len(b) > cap:
        raise Length(f"{name}: text of {len(b)} bytes does not fit in {cap} bytes", name)
    return len(b), b.ljust(cap, b"\0")


# --- header ----------------------------------------------------------------------------------


def decode_header(b: bytes) -> Header:
    """The header of any message (magic and version checked), to dispatch on `kind`."""
    if len(b) < HEADER.size:
        raise Truncated(
            f"{HEADER_TYPE_NAME}: {len(b)} bytes is too short, the message is {HEADER.size} bytes"
        )
    h = Header(*HEADER.unpack_from(b, 0))
    if h.magic != MAGIC:
        raise Magic(f"bad magic {h.magic:#010x} (not a PoseRefer message)")
    if h.schema_version != SCHEMA_VERSION:
        raise Version(f"schema version {h.schema_version}, this reader reads {SCHEMA_VERSION}")
    return h


def peek_kind(b: bytes) -> int:
    return decode_header(b).kind


# --- PoseFrame -------------------------------------------------------------------------------


def decode_pose_frame(b: bytes) -> PoseFrame:
    """Validates `b` like the Rust decoder and returns the frame."""
    b = bytes(b)
    _check_size(b, POSE_FRAME.size, POSE_FRAME_TYPE_NAME)
    v = POSE_FRAME.unpack(b)
    h = Header(*v[0:7])
    _check_header(h, KIND_POSE_FRAME, POSE_FRAME_TYPE_NAME)
    frame_index, joint_count, frame_rate_mhz, rec_len, rec_raw = v[7:12]
    flat = v[12 : 12 + 3 * MAX_JOINTS]
    confidence = v[12 + 3 * MAX_JOINTS]
    n = _count("joint_count", joint_count, MAX_JOINTS)
    if n == 0:
        raise Empty("joint_count: must not be empty", "joint_count")
    if not 1 <= frame_rate_mhz <= 1_000_000:
        raise Range(f"frame_rate_mhz: value {frame_rate_mhz} is out of range", "frame_rate_mhz")
    rec = _text("recording_id", rec_len, rec_raw, ID_TEXT, nonempty=True)
    _finite("joints", flat[: 3 * n])
    _zero_bytes("joints", b[POSE_JOINTS_OFFSET + 12 * n : POSE_CONFIDENCE_OFFSET])
    _in_range("confidence", confidence, 0.0, 1.0)
    joints = [tuple(flat[3 * i : 3 * i + 3]) for i in range(n)]
    return PoseFrame(
        sequence=h.sequence,
        event_time_ns=h.event_time_ns,
        source=h.source,
        frame_index=frame_index,
        frame_rate_mhz=frame_rate_mhz,
        recording_id=rec,
        joints=joints,  # type: ignore[arg-type]
        confidence=confidence,
    )


def encode_pose_frame(f: PoseFrame) -> bytes:
    """The 776 wire bytes of `f`; raises `WireError` when the Rust decoder would reject them."""
    n = len(f.joints)
    _count("joint_count", n, MAX_JOINTS)
    rec_len, rec_raw = _text_field(f.recording_id, ID_TEXT, "recording_id")
    flat = [float(c) for j in f.joints for c in j]
    if len(flat) != 3 * n:
        raise Length("joints: every joint is (x, y, z)", "joints")
    flat += [0.0] * (3 * (MAX_JOINTS - n))
    b = POSE_FRAME.pack(
        MAGIC, SCHEMA_VERSION, KIND_POSE_FRAME, f.sequence, f.event_time_ns, f.source, 0,
        f.frame_index, n, f.frame_rate_mhz, rec_len, rec_raw, *flat, f.confidence,
    )
    # Decoding applies every remaining rule (finite, ranges, non-empty id).
    decode_pose_frame(b)
    return b


# --- Decision --------------------------------------------------------------------------------


def decode_decision(b: bytes) -> Decision:
    """Validates `b` like the Rust decoder and returns the decision."""
    b = bytes(b)
    _check_size(b, DECISION.size, DECISION_TYPE_NAME)
    v = DECISION.unpack(b)
    h = Header(*v[0:7])
    _check_header(h, KIND_DECISION, DECISION_TYPE_NAME)
    ref_len, ref_raw, rec_len, rec_raw, bun_len, bun_raw, cfg_len, cfg_raw = v[7:15]
    mode, ranked_count, confidence, reason = v[15:19]
    indices = v[19 : 19 + MAX_OBJECTS]
    ids_flat = v[19 + MAX_OBJECTS : 19 + 3 * MAX_OBJECTS]
    scores = v[19 + 3 * MAX_OBJECTS : 19 + 4 * MAX_OBJECTS]
    ref = _text("reference_id", ref_len, ref_raw, ID_TEXT, nonempty=True)
    rec = _text("recording_id", rec_len, rec_raw, ID_TEXT, nonempty=True)
    bundle = _text("bundle_id", bun_len, bun_raw, BUNDLE_TEXT, nonempty=False)
    config = _text("config", cfg_len, cfg_raw, SHORT_TEXT, nonempty=False)
    if mode > MODE_NONE:
        raise Range(f"mode: value {mode} is out of range", "mode")
    n = _count("ranked_count", ranked_count, MAX_OBJECTS)
    _in_range("confidence", confidence, 0.0, 1.0)
    unranked = mode == MODE_NONE
    if reason > REASON_MAX or unranked != (reason != 0):
        raise Range(f"reason: value {reason} is out of range", "reason")
    if unranked and n != 0:
        raise Range(f"ranked_count: value {n} is out of range", "ranked_count")
    seen = set()
    for i in indices[:n]:
        if i >= MAX_OBJECTS or i in seen:
            raise Range(f"ranked_indices: value {i} is out of range", "ranked_indices")
        seen.add(i)
    if any(indices[n:]):
        raise NonZeroPadding("ranked_indices: bytes past the length are not zero", "ranked_indices")
    ids = []
    for k in range(n):
        ids.append(_text("ranked_ids", ids_flat[2 * k], ids_flat[2 * k + 1], OBJECT_ID_TEXT, False))
    _zero_bytes("ranked_ids", b[DECISION_IDS_OFFSET + 64 * n : DECISION_SCORES_OFFSET])
    _finite("ranked_scores", scores[:n])
    _zero_bytes("ranked_scores", b[DECISION_SCORES_OFFSET + 4 * n :])
    return Decision(
        sequence=h.sequence,
        event_time_ns=h.event_time_ns,
        source=h.source,
        reference_id=ref,
        recording_id=rec,
        bundle_id=bundle,
        config=config,
        mode=mode,
        reason=reason,
        confidence=confidence,
        ranked_indices=list(indices[:n]),
        ranked_ids=ids,
        ranked_scores=list(scores[:n]),
    )


def encode_decision(d: Decision) -> bytes:
    """The 4888 wire bytes of `d`; raises `WireError` when the Rust decoder would reject them."""
    n = len(d.ranked_indices)
    if len(d.ranked_ids) != n or len(d.ranked_scores) != n:
        raise Length("ranked_*: indices, ids and scores must have one entry each", "ranked_count")
    _count("ranked_count", n, MAX_OBJECTS)
    texts = [
        _text_field(d.reference_id, ID_TEXT, "reference_id"),
        _text_field(d.recording_id, ID_TEXT, "recording_id"),
        _text_field(d.bundle_id, BUNDLE_TEXT, "bundle_id"),
        _text_field(d.config, SHORT_TEXT, "config"),
    ]
    ids = [_text_field(s, OBJECT_ID_TEXT, "ranked_ids") for s in d.ranked_ids]
    ids += [(0, b"\0" * OBJECT_ID_TEXT)] * (MAX_OBJECTS - n)
    b = DECISION.pack(
        MAGIC, SCHEMA_VERSION, KIND_DECISION, d.sequence, d.event_time_ns, d.source, 0,
        *[x for t in texts for x in t],
        d.mode, n, d.confidence, d.reason,
        *(list(d.ranked_indices) + [0] * (MAX_OBJECTS - n)),
        *[x for t in ids for x in t],
        *(list(d.ranked_scores) + [0.0] * (MAX_OBJECTS - n)),
    )
    decode_decision(b)
    return b


__all__ = [
    "MAGIC", "SCHEMA_VERSION", "MAX_JOINTS", "MAX_OBJECTS", "HEADER", "POSE_FRAME", "DECISION",
    "Header", "PoseFrame", "Decision", "WireError", "Truncated", "TrailingBytes", "Magic",
    "Version", "Kind", "Length", "Utf8", "NonZeroPadding", "NonFinite", "Range", "Empty",
    "decode_header", "peek_kind", "decode_pose_frame", "encode_pose_frame", "decode_decision",
    "encode_decision",
]
