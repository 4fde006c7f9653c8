"""The Python end of `messages/tests/python.rs`: `poserefer.wire` against the Rust decoder.

    python golden.py DIR

reads `DIR/rust/` (the Rust examples: `index.json` with each one's type, place in `blob.bin`
and fields as the dataclass has them) and `DIR/corrupt/` (inputs to decode), writes
`DIR/python/` (examples of its own, with their fields), and prints one JSON object:
`{"rust": {name: "ok" | what differs}, "corrupt": {name: "ok" | the error's details()}}`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

from poserefer import pipeline as pl
from poserefer import wire as w


def as_json(m) -> object:
    """A message's fields as plain JSON values (tuples as lists, enums as ints)."""
    return json.loads(json.dumps(dataclasses.asdict(m)))


def load(d: str):
    with open(os.path.join(d, "index.json")) as f:
        index = json.load(f)
    with open(os.path.join(d, "blob.bin"), "rb") as f:
        blob = f.read()
    for e in index:
        yield e, blob[e["at"] : e["at"] + e["len"]]


def check_rust(d: str) -> dict:
    out = {}
    for e, b in load(d):
        cls = w.BY_NAME[e["type"]]
        try:
            m = cls.decode(b)
        except w.WireError as err:
            out[e["name"]] = f"refused: {err!r} {err.details()}"
            continue
        got = as_json(m)
        if got != e["fields"]:
            diff = {k: (got.get(k), e["fields"].get(k)) for k in set(got) | set(e["fields"]) if got.get(k) != e["fields"].get(k)}
            out[e["name"]] = f"fields differ (python, rust): {diff}"
            continue
        if type(m) is not type(w.decode(b)):
            out[e["name"]] = "decode() dispatched to another type"
            continue
        again = m.encode()
        if again != b:
            first = next(i for i in range(len(b)) if again[i] != b[i])
            out[e["name"]] = f"re-encoded bytes differ from byte {first}"
            continue
        out[e["name"]] = "ok"
    return out


def python_examples() -> list:
    """Examples unlike the Rust ones: other counts, non-ASCII text, other modes and states."""
    H = lambda seq, t, src=0x9000: w.Header(sequence=seq, event_time_ns=t, source=src)  # noqa: E731
    joints = [(0.1 * j + 0.003, 1.7 - 0.05 * j, -0.3 + 0.01 * j) for j in range(22)]
    return [
        ("frame22", w.PoseFrame(H(7, 1_000_000_000), 1000, 29970, "py-capture-ünïcode", joints, 0.5)),
        ("frame1", w.PoseFrame(H(0, 0, 1), 0, 1, "x", [(-1e30, 3.4e38, -0.0)], 0.0)),
        ("scene", w.SceneGraph(H(1, 5), "FloorPlan301", "take-é", [
            w.SceneObject("Lamp_1", "lamp", (1.0, 0.5, 2.0), (0.3, 0.3, 1.2)),
            w.SceneObject("CoffeeTable_2", "coffee table", (-1.5, 0.25, 0.0), (1.2, 0.5, 0.6)),
            w.SceneObject("ü" * 30, "vase", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ])),
        ("cue", w.ReferenceCue(H(3, 2_250_000_000), "ref-ü-1", "take-1", -1, 1.25, 2.25,
                               "mets ça sur cette lampe là", "cette lampe",
                               [w.WordTiming(0, 4, 1.0, 1.2), w.WordTiming(5, 8, 1.25, 1.5),
                                w.WordTiming(13, 18, 1.6, 1.9), w.WordTiming(19, 24, 1.95, 2.2),
                                w.WordTiming(25, 28, 2.2, 2.25)])),
        ("cue_hold", w.ReferenceCue(H(4, 9), "r", "t", 0, 0.0, 0.0, "x", "", [])),
        ("truth", w.GroundTruth(H(3, 2_250_000_000), "ref-ü-1", "take-1", "Lamp_1")),
        ("pose_scores", w.PoseScores(H(9, 1), "ref-9", "bundle-py", 7, ["P", "PT", "PT_minilm"],
                                     [[0.01 * (o * 6 + f) for f in range(6)] for o in range(7)],
                                     [[c - 0.5 * o for o in range(7)] for c in range(3)])),
        ("text_scores_no_config", w.TextScores(H(2, 3), "ref-2", "b" * 68, 5, [], [])),
        ("text_scores", w.TextScores(H(2, 3), "ref-3", "bundle", 64, ["T"], [[0.25 * o for o in range(64)]])),
        ("decision_pose_only", w.Decision(H(0, 5_000_000_000), "py-ref-1", "py-capture", "bundle-from-python", "PT",
                                          w.Mode.POSE_ONLY, 0.625, w.Reason.NONE, [4, 0, 9],
                                          ["lamp", "cup", "vase"], [2.5, -0.25, -1.0])),
        ("decision_none", w.Decision(H(1, 6), "py-ref-2", "py-capture", "", "", w.Mode.NONE, 0.0,
                                     w.Reason.NOT_SCORED_FOR_CONFIG, [], [], [])),
        ("end", w.EndOfRecording(H(5, 3_300_000_000), w.END_OF_STREAM, 42, 43)),
        ("health", w.StageHealth(H(11, 0), "pose-replay", w.HealthState.DEGRADED, 4242, 123456789, "mocap: 2 markers lost")),
        ("metrics", w.StageMetrics(H(1, 0), "speech-replay", 1, 2, 3, 4, 0.5, 99.25, 1.0)),
        ("control_status", w.Control(H(0, 0), 77, w.Command.STATUS, "", "")),
        ("control_start", w.Control(H(1, 0), 78, w.Command.START, "affordance", "config=PT\nspin_us=0")),
        ("reply", w.ControlReply(H(0, 0), 78, w.ReplyStatus.ERROR, "no stage “affordanc”")),
    ]


def write_python(d: str) -> None:
    os.makedirs(d, exist_ok=True)
    blob = bytearray()
    index = []
    for name, m in python_examples():
        b = m.encode()
        index.append({"name": name, "type": type(m).__name__, "at": len(blob), "len": len(b), "fields": as_json(type(m).decode(b))})
        blob += b
    with open(os.path.join(d, "blob.bin"), "wb") as f:
        f.write(blob)
    with open(os.path.join(d, "index.json"), "w") as f:
        json.dump(index, f)


def check_corrupt(d: str) -> dict:
    out = {}
    for e, b in load(d):
        try:
            w.BY_NAME[e["type"]].decode(b)
            out[e["name"]] = "ok"
        except w.WireError as err:
            out[e["name"]] = err.details()
    return out


def check_spec() -> list:
    """The package against `pipeline.toml` (generated from the Rust constants): every type's
    layout, kind, name and size; every topic's type; the attach-slot hash."""
    problems = []
    layouts = {m["name"]: m for m in pl.SPEC["message"]}
    for cls in (w.Header, w.SceneObject, w.WordTiming, *w.MESSAGES):
        m = layouts.get(cls.__name__)
        if m is None:
            problems.append(f"{cls.__name__}: not in pipeline.toml")
            continue
        if [tuple(f) for f in m["fields"]] != list(cls.LAYOUT):
            problems.append(f"{cls.__name__}: layout {cls.LAYOUT} != {m['fields']}")
        if cls in w.MESSAGES and (m["kind"], m["type_name"], m["size"]) != (cls.KIND, cls.TYPE_NAME, cls.SIZE):
            problems.append(f"{cls.__name__}: {(m['kind'], m['type_name'], m['size'])}")
    if len(layouts) != 3 + len(w.MESSAGES):
        problems.append(f"pipeline.toml has {len(layouts)} types")
    for t in pl.TOPICS.values():
        if (t.message.TYPE_NAME, t.message.SIZE) != (t.type_name, t.size):
            problems.append(f"topic {t.name}: {t.type_name} {t.size}")
    for port_id, slot in pl.IOX["attach_slot_examples"]:
        if pl.attach_slot(int(port_id)) != slot:
            problems.append(f"attach_slot({port_id}) = {pl.attach_slot(int(port_id))}, not {slot}")
    return problems


def main() -> None:
    root = sys.argv[1]
    report = {"rust": check_rust(os.path.join(root, "rust")), "spec": check_spec()}
    write_python(os.path.join(root, "python"))
    report["corrupt"] = check_corrupt(os.path.join(root, "corrupt"))
    print(json.dumps(report))


if __name__ == "__main__":
    main()
