"""The pipeline as the Rust runtime runs it, read from `pipeline.toml` beside this module.

That file is generated from the Rust constants (`stages/runtime/src/foreign.rs`) and a Rust
test fails when it drifts, so nothing here is a second hand-kept list: the topics and their
versioned types, who writes and who reads each (the runtime's graph), the names of services
and keys (`poserefer/<ns>/<topic>`, `.../wake`, `.../attached`, `.../latch`, nodes, Zenoh keys
and liveliness tokens), and the iceoryx2 settings a foreign port must match.

    from poserefer import pipeline
    t = pipeline.topic("pose-frames")        # Topic(name, type_name, ..., writers, readers)
    n = pipeline.Names("lab")                # every name in namespace "lab"
    n.iox_service("pose-frames")             # 'poserefer/lab/pose-frames'
    pipeline.outputs("speech-replay")        # the topics a stage writes
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Dict, List, Optional, Tuple

from . import wire

SPEC_FILE = "pipeline.toml"


def _load() -> dict:
    return tomllib.loads(resources.files(__package__).joinpath(SPEC_FILE).read_text("utf-8"))


SPEC: dict = _load()
"""The parsed `pipeline.toml`."""

if SPEC["schema_version"] != wire.SCHEMA_VERSION or SPEC["magic"] != wire.MAGIC:
    raise ImportError(
        f"{SPEC_FILE} is for schema {SPEC['schema_version']}, poserefer.wire for {wire.SCHEMA_VERSION}: "
        "the package is inconsistent (regenerate pipeline.toml from the Rust workspace)"
    )


@dataclass(frozen=True)
class Topic:
    """One edge of the pipeline: its messages' type and how its publishers behave.

    `latched`: a late subscriber gets the last message (a queryable on Zenoh). `lossy`: a full
    subscriber queue drops its oldest message (else it holds the publisher back). `history`:
    how many of its last messages a publisher keeps for subscribers that come later."""

    name: str
    type_name: str
    kind: int
    size: int
    latched: bool
    lossy: bool
    history: int
    writers: Tuple[str, ...]
    readers: Tuple[str, ...]
    # For an end-mark topic: the data topic whose messages its marks count.
    closes: Optional[str] = None

    @property
    def message(self):
        """The `poserefer.wire` class of its messages."""
        return wire.BY_KIND[self.kind]

    @property
    def reliable(self) -> bool:
        return not self.lossy


TOPICS: Dict[str, Topic] = {
    t["name"]: Topic(
        t["name"], t["type_name"], t["kind"], t["size"], t["latched"], t["lossy"], t["history"],
        tuple(t["writers"]), tuple(t["readers"]), t.get("closes"),
    )
    for t in SPEC["topic"]
}
"""Every topic by name."""

CORE_STAGES: Tuple[str, ...] = tuple(SPEC["stages"]["core"])
ALL_STAGES: Tuple[str, ...] = tuple(SPEC["stages"]["all"])
HEARTBEAT_S: float = SPEC["stages"]["heartbeat_ms"] / 1000.0
HEALTH: str = SPEC["stages"]["health_topic"]
"""The topic every stage says it is alive on."""

IOX: dict = SPEC["iceoryx2"]
"""The iceoryx2 settings a foreign port must match (`IoxOptions::default()` and the event ids)."""
ZENOH: dict = SPEC["zenoh"]

EVENT_DATA: int = IOX["event_data"]
EVENT_LATCH_REQUEST: int = IOX["event_latch_request"]
EVENT_LATCH_STOP: int = IOX["event_latch_stop"]
EVENT_HELLO: int = IOX["event_hello"]
ATTACH_SLOTS: int = IOX["attach_slots"]
_MULT = int(IOX["attach_slot_multiplier"], 16)
_SHIFT = IOX["attach_slot_shift"]
_M64 = (1 << 64) - 1


def topic(name: str) -> Topic:
    """The topic called `name` (KeyError naming the known ones otherwise)."""
    try:
        return TOPICS[name]
    except KeyError:
        raise KeyError(f"no topic {name!r}; the pipeline's topics: {', '.join(TOPICS)}") from None


def outputs(stage: str) -> List[str]:
    """The topics `stage` writes, per the graph."""
    return [t.name for t in TOPICS.values() if stage in t.writers]


def inputs(stage: str) -> List[str]:
    """The topics `stage` reads, per the graph."""
    return [t.name for t in TOPICS.values() if stage in t.readers]


def attach_slot(port_id: int) -> int:
    """A subscriber's event id on a reliable topic's `attached` service (the Rust
    `iox::attach_slot`): how it answers a new publisher's hello."""
    x = (port_id & _M64) ^ ((port_id >> 64) & _M64)
    return (((x * _MULT) & _M64) >> _SHIFT) % ATTACH_SLOTS


def check_name(what: str, name: str) -> str:
    """A namespace, topic or stage name as the runtime takes it (1..=32 of a-z 0-9 - _)."""
    rules = SPEC["names"]
    ok = 0 < len(name) <= rules["name_max_len"] and all(c in rules["name_chars"] for c in name)
    if not ok:
        raise ValueError(f"{what} {name!r}: use 1..=32 characters of a-z, 0-9, '-' and '_'")
    return name


class Names:
    """Every iceoryx2 service, node and Zenoh key of namespace `ns`, from the patterns of
    `pipeline.toml` (the Rust `names::Namespace`)."""

    def __init__(self, ns: str):
        self.ns = check_name("namespace", ns)
        self._p = SPEC["names"]

    def _fill(self, key: str, topic: Optional[str] = None, stage: Optional[str] = None) -> str:
        s = self._p[key].replace("{ns}", self.ns)
        if topic is not None:
            s = s.replace("{topic}", topic)
        if stage is not None:
            s = s.replace("{stage}", stage)
        return s

    def iox_service(self, topic: str) -> str:
        return self._fill("service", topic=topic)

    def iox_wake(self, topic: str) -> str:
        return self._fill("wake", topic=topic)

    def iox_attached(self, topic: str) -> str:
        return self._fill("attached", topic=topic)

    def iox_latch(self, topic: str) -> str:
        return self._fill("latch", topic=topic)

    def iox_node(self, stage: str) -> str:
        return self._fill("node", stage=stage)

    def iox_node_prefix(self) -> str:
        return self._fill("node_prefix")

    def zenoh_key(self, topic: str) -> str:
        return self._fill("zenoh_key", topic=topic)

    def zenoh_alive(self, stage: str) -> str:
        return self._fill("alive", stage=stage)

    def zenoh_alive_all(self) -> str:
        return self._fill("alive_all")

    def zenoh_alive_prefix(self) -> str:
        return self._fill("alive_prefix")


__all__ = [
    "SPEC", "Topic", "TOPICS", "CORE_STAGES", "ALL_STAGES", "HEARTBEAT_S", "HEALTH", "IOX", "ZENOH",
    "EVENT_DATA", "EVENT_LATCH_REQUEST", "EVENT_LATCH_STOP", "EVENT_HELLO", "ATTACH_SLOTS",
    "topic", "outputs", "inputs", "attach_slot", "check_name", "Names",
]
