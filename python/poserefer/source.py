"""`Source` stands in for a stage of the pipeline (a lab's mocap bridge for `pose-replay`, a
streaming recogniser for `speech-replay`), and `Listener` reads a topic (decisions first of
all), on iceoryx2 (one host) or Zenoh (across hosts).

    from poserefer import Source, Listener

    with Source("lab", "pose-replay") as src:            # iceoryx2, as the stage itself
        src.wait_for_readers()                           # affordance said it is running
        src.send_scene(scene_id="room-1", recording_id="take-1",
                       objects=[("lamp_1", "lamp", (1.0, 0.5, 2.0), (0.3, 0.3, 1.2))])
        for i, joints in enumerate(capture()):
            src.send_frame(joints, frame_index=i, recording_id="take-1")
        src.end_recording("take-1")

    with Listener("lab", "decisions") as decisions:
        for d in decisions:                              # wire.Decision, validated
            print(d.reference_id, d.mode_name, d.ranked_ids[:1])

Both take `transport="zenoh"` with `connect=["tls/router:7447"]` and `tls=TlsFiles.from_dir(
"lab-certs", "pose-replay")` (the certificate of the stage stood in for, so a router's access
control lets the source write that stage's topics).
"""

from __future__ import annotations

import logging
import os
import queue
import secrets
import threading
import time
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union

from . import pipeline as pl
from . import wire

log = logging.getLogger("poserefer")

IOX = "iceoryx2"
ZENOH = "zenoh"
TRANSPORTS = (IOX, ZENOH)

# The mark topic that closes each data topic (`EndOfRecording.next_sequence` counts the
# data topic's messages), from pipeline.toml.
_CLOSES: Dict[str, str] = {t.name: t.closes for t in pl.TOPICS.values() if t.closes}


def _transport(
    transport: str,
    namespace: str,
    stage: str,
    *,
    connect: Sequence[str],
    listen: Sequence[str],
    tls,
    lowlatency: Optional[bool],
    announce: bool,
    mode: str = "peer",
):
    if transport == IOX:
        if connect or listen or tls is not None or mode != "peer":
            raise ValueError("connect, listen, tls and mode are Zenoh settings; iceoryx2 needs none")
        from .iox import IoxTransport

        return IoxTransport(namespace, stage)
    if transport == ZENOH:
        from .zen import TlsFiles, ZenohTransport

        if isinstance(tls, str):
            tls = TlsFiles.from_dir(tls, stage)
        return ZenohTransport(
            namespace, stage, connect=connect, listen=listen, tls=tls, lowlatency=lowlatency, announce=announce,
            mode=mode,
        )
    raise ValueError(f"transport {transport!r}: use {IOX!r} or {ZENOH!r}")


def instance_id() -> int:
    """A random non-zero 32-bit id for a process's messages (`Header.source`), as the Rust
    stages draw one per process: readers tell a restarted writer's sequences apart by it."""
    return secrets.randbits(32) or 1


class _Out:
    """One topic's port with its sequence counter."""

    def __init__(self, port, topic: pl.Topic):
        self.port = port
        self.topic = topic
        self.next = 0
        self.lock = threading.Lock()
        # Per recording id: messages sent (for end marks) and the last event time.
        self.counts: Dict[str, int] = {}
        self.last_time: Dict[str, int] = {}


class Source:
    """Stands in for `stage` of pipeline `namespace`, writing that stage's topics (per the
    graph in `pipeline.toml`, or `topics`) as the stage would:

    - on iceoryx2 it is the node `poserefer/<ns>/<stage>` (the stages' liveness sees it) and
      its ports follow the Rust `IoxBus`'s protocol (`poserefer.iox`); on Zenoh it is a peer
      (or, `mode="client"`, a client of the router it dials)
      with the liveliness token `poserefer/<ns>/alive/<stage>` (`poserefer.zen`);
    - every header carries this source's random non-zero instance id and a per-topic
      sequence counted from 0;
    - it says it is running on `health`, as `stage`, every 50 ms from a background thread
      (`heartbeat=False` to leave that to the caller's `heartbeat()`), and stopping on close;
    - `wait_for_readers` waits until the topics' readers have said they are running.

    On a reliable topic a send waits while a reader's queue is full: nothing is lost at full
    speed, and a slow reader slows the source down (as `--speed 0` replays)."""

    def __init__(
        self,
        namespace: str,
        stage: str,
        transport: str = IOX,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        tls=None,
        lowlatency: Optional[bool] = None,
        topics: Optional[Iterable[str]] = None,
        heartbeat: bool = True,
        mode: str = "peer",
    ):
        self.namespace = namespace
        self.stage = pl.check_name("stage", stage)
        self.transport_name = transport
        self.instance = instance_id()
        self._started = time.monotonic()
        self._t = _transport(
            transport, namespace, stage, connect=connect, listen=listen, tls=tls, lowlatency=lowlatency, announce=True,
            mode=mode,
        )
        self._outs: Dict[str, _Out] = {}
        self._lock = threading.Lock()
        self._closed = False
        names = list(pl.outputs(stage) if topics is None else topics)
        if pl.HEALTH not in names:
            names.append(pl.HEALTH)
        try:
            for name in names:
                self._out(name)
        except BaseException:
            self.close()
            raise
        self._hb_stop = threading.Event()
        self._hb: Optional[threading.Thread] = None
        self.health(wire.HealthState.RUNNING, "running")
        if heartbeat:
            self._hb = threading.Thread(target=self._beat, name=f"poserefer-heartbeat-{stage}", daemon=True)
            self._hb.start()

    # --- ports ------------------------------------------------------------------------------

    @property
    def transport(self):
        """The transport object (`IoxTransport` or `ZenohTransport`)."""
        return self._t

    def _out(self, name: str) -> _Out:
        with self._lock:
            out = self._outs.get(name)
            if out is None:
                if self._closed:
                    raise RuntimeError("the source is closed")
                t = pl.topic(name)
                out = _Out(self._t.publisher(t), t)
                self._outs[name] = out
            return out

    def wait_for_subscribers(self, topic: str, timeout: float = 10.0) -> bool:
        """Whether `topic` has a subscriber within `timeout` seconds (iceoryx2: one has opened
        the topic's service; Zenoh: one matches its key, which a put needs, or nobody gets
        it). Readers that have said RUNNING (`wait_for_readers`) have made theirs."""
        out = self._out(topic)
        deadline = time.monotonic() + timeout
        while out.port.subscribers() == 0:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def greeting(self, topic: str) -> Optional[Dict[str, int]]:
        """iceoryx2, a reliable topic: how its publisher's handshake went when it was made
        (`{"subscribers": n, "unanswered": k}`: n subscribers were asked to attach, k did not
        answer within `settle_ms`); None otherwise."""
        return getattr(self._out(topic).port, "greeting", None)

    def next_sequence(self, topic: str) -> int:
        """The header sequence the next message on `topic` will carry."""
        return self._out(topic).next

    def send(self, topic: str, message: wire.Message) -> wire.Message:
        """Sends `message` on `topic` with this source's instance id and the topic's next
        sequence in its header (its event time is the caller's); returns it as sent."""
        out = self._out(topic)
        if not isinstance(message, out.topic.message):
            raise TypeError(f"{topic} carries {out.topic.message.__name__}, not {type(message).__name__}")
        with out.lock:
            message.header.sequence = out.next
            message.header.source = self.instance
            payload = message.encode()
            out.port.send(payload)
            out.next += 1
            rec = getattr(message, "recording_id", None)
            if rec is not None:
                out.counts[rec] = out.counts.get(rec, 0) + 1
                out.last_time[rec] = message.header.event_time_ns
        return message

    # --- health -----------------------------------------------------------------------------

    def health(self, state: int = wire.HealthState.RUNNING, status: str = "running") -> None:
        """Says `state` on `health` as the stage, stamped with this host's wall clock (the
        launcher of another host compares its own clock with it)."""
        h = wire.StageHealth(
            header=wire.Header(event_time_ns=time.time_ns()),
            stage=self.stage,
            state=state,
            pid=os.getpid() & 0xFFFFFFFF,
            uptime_ns=int((time.monotonic() - self._started) * 1e9),
            status=status.encode("utf-8")[: wire.STATUS_TEXT].decode("utf-8", "ignore"),
        )
        self.send(pl.HEALTH, h)

    heartbeat = health

    def _beat(self) -> None:
        while not self._hb_stop.wait(pl.HEARTBEAT_S):
            try:
                self.health()
            except Exception as e:  # a closed port at shutdown, or a transport failure
                if not self._hb_stop.is_set():
                    log.warning("%s: heartbeat failed: %r", self.stage, e)
                return

    def alive_stages(self) -> List[str]:
        """The stages of the namespace that are alive (nodes on iceoryx2, liveliness tokens
        on Zenoh)."""
        return self._t.alive_stages()

    def wait_for_readers(
        self,
        topics: Optional[Iterable[str]] = None,
        timeout: float = 10.0,
        readers: Optional[Iterable[str]] = None,
    ) -> List[str]:
        """Waits up to `timeout` seconds until every reader of `topics` (default: the topics
        this source writes, but health) has said RUNNING on `health`, as the replays do
        (`Endpoints::wait_for_readers`); returns the ones still missing. The readers are the
        graph's, among the core stages (an observer such as the recorder runs only where a
        launch file places it: name it in `readers` to wait for it too)."""
        names = [t for t in (topics if topics is not None else self._outs) if t != pl.HEALTH]
        if readers is None:
            want = {r for t in names for r in pl.topic(t).readers if r in pl.CORE_STAGES}
        else:
            want = set(readers)
        want.discard(self.stage)
        missing = set(want)
        if not missing or timeout <= 0:
            return sorted(missing)
        sub = self._t.subscriber(pl.topic(pl.HEALTH))
        try:
            deadline = time.monotonic() + timeout
            while missing:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                b = sub.recv(min(left, 0.1))
                if b is None:
                    continue
                try:
                    h = wire.StageHealth.decode(b)
                except wire.WireError:
                    continue
                if h.state == wire.HealthState.RUNNING:
                    missing.discard(h.stage)
        finally:
            sub.close()
        if missing:
            log.warning("%s: starting without these readers: %s", self.stage, sorted(missing))
        return sorted(missing)

    # --- convenience ------------------------------------------------------------------------

    def send_frame(
        self,
        joints: Sequence[Sequence[float]],
        *,
        frame_index: int,
        recording_id: str,
        event_time_ns: Optional[int] = None,
        rate_hz: float = 30.0,
        confidence: float = 1.0,
        topic: str = "pose-frames",
    ) -> wire.PoseFrame:
        """One pose: `joints` are 1..=55 (x, y, z) in metres, in the scene's frame. The event
        time defaults to `frame_index / rate_hz` (as pose-replay's); a live capture gives its
        own clock's time."""
        if event_time_ns is None:
            event_time_ns = int(frame_index / rate_hz * 1e9)
        f = wire.PoseFrame(
            header=wire.Header(event_time_ns=event_time_ns),
            frame_index=frame_index,
            frame_rate_mhz=min(1_000_000, max(1, round(rate_hz * 1000))),
            recording_id=recording_id,
            joints=[tuple(j) for j in joints],
            confidence=confidence,
        )
        return self.send(topic, f)

    def send_cue(
        self,
        *,
        reference_id: str,
        recording_id: str,
        utterance: str,
        phrase: str = "",
        phrase_window: Tuple[float, float],
        hold_frame: Optional[int] = None,
        words: Iterable[Union[wire.WordTiming, Tuple[str, float, float]]] = (),
        event_time_ns: Optional[int] = None,
        topic: str = "cues",
    ) -> wire.ReferenceCue:
        """One reference to resolve: the utterance, its referring phrase (`that lamp`), the
        phrase window in seconds of the recording, the gesture's hold frame if known, and word
        timings, as `WordTiming`s or (word, start_s, end_s) found in the utterance in order
        (as speech-replay finds the dataset's; a word not found is left out). The event time
        defaults to the phrase's end (as speech-replay's)."""
        start, end = phrase_window
        if event_time_ns is None:
            event_time_ns = int(max(end, 0.0) * 1e9)
        c = wire.ReferenceCue(
            header=wire.Header(event_time_ns=event_time_ns),
            reference_id=reference_id,
            recording_id=recording_id,
            hold_frame=-1 if hold_frame is None else hold_frame,
            phrase_start_s=float(start),
            phrase_end_s=float(end),
            utterance=utterance,
            phrase=phrase,
            words=word_timings(utterance, words),
        )
        return self.send(topic, c)

    def send_scene(
        self,
        *,
        scene_id: str,
        recording_id: str,
        objects: Iterable[Union[wire.SceneObject, Tuple[str, str, Sequence[float], Sequence[float]]]],
        event_time_ns: int = 0,
        topic: str = "scene",
    ) -> wire.SceneGraph:
        """The room's objects as the recording sees them (latched: late readers get it):
        `SceneObject`s or (id, category, centre, size) with centre and size in metres."""
        objs = [
            o if isinstance(o, wire.SceneObject) else wire.SceneObject(o[0], o[1], tuple(o[2]), tuple(o[3]))
            for o in objects
        ]
        g = wire.SceneGraph(
            header=wire.Header(event_time_ns=event_time_ns), scene_id=scene_id, recording_id=recording_id, objects=objs
        )
        return self.send(topic, g)

    def send_ground_truth(
        self,
        *,
        reference_id: str,
        recording_id: str,
        target_object_id: str,
        event_time_ns: int = 0,
        topic: str = "ground-truth",
    ) -> wire.GroundTruth:
        """The annotated target of a reference, for the scorer."""
        g = wire.GroundTruth(
            header=wire.Header(event_time_ns=event_time_ns),
            reference_id=reference_id,
            recording_id=recording_id,
            target_object_id=target_object_id,
        )
        return self.send(topic, g)

    def _mark_topic(self, topic: Optional[str]) -> str:
        if topic is not None:
            return topic
        # The stage's mark topic per the graph (or the one this source writes).
        mine = sorted({t for t in [*pl.outputs(self.stage), *self._outs] if t in _CLOSES})
        if len(mine) != 1:
            raise ValueError(f"{self.stage} writes {len(mine)} mark topics; name one with topic=")
        return mine[0]

    def end_recording(
        self,
        recording_id: str,
        *,
        event_time_ns: Optional[int] = None,
        frame_count: Optional[int] = None,
        topic: Optional[str] = None,
    ) -> wire.EndOfRecording:
        """No item of `recording_id` follows: the stage's end mark (`pose-end`, `cues-end`)
        with the number of items sent for it on the data topic it closes, that topic's next
        sequence, and as event time the watermark (default: the last item's)."""
        mark = self._mark_topic(topic)
        data = self._out(_CLOSES[mark])
        with data.lock:
            n = data.counts.get(recording_id, 0) if frame_count is None else frame_count
            t = data.last_time.get(recording_id, 0) if event_time_ns is None else event_time_ns
            nxt = data.next
        e = wire.EndOfRecording(
            header=wire.Header(event_time_ns=t), recording_id=recording_id, frame_count=n, next_sequence=nxt
        )
        return self.send(mark, e)

    def end_stream(self, *, frame_count: int = 0, topic: Optional[str] = None) -> wire.EndOfRecording:
        """The mark that ends a whole replay (recording id `*`)."""
        return self.end_recording(wire.END_OF_STREAM, frame_count=frame_count, topic=topic, event_time_ns=0)

    # --- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        """Says `stopping` on health, stops the heartbeat and closes every port and the node
        or session. Idempotent."""
        if getattr(self, "_hb_stop", None) is not None:
            self._hb_stop.set()
            if self._hb is not None:
                self._hb.join(timeout=2.0)
                self._hb = None
        with self._lock:
            if self._closed:
                return
            health = self._outs.get(pl.HEALTH)
        if health is not None and getattr(self, "_hb_stop", None) is not None:
            try:
                self.health(wire.HealthState.STOPPING, "stopping")
            except Exception as e:  # pragma: no cover
                log.debug("stopping health: %r", e)
        with self._lock:
            self._closed = True
            outs, self._outs = list(self._outs.values()), {}
        for out in outs:
            with out.lock:
                out.port.close()
        self._t.close()

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def word_timings(
    utterance: str, words: Iterable[Union[wire.WordTiming, Tuple[str, float, float]]]
) -> List[wire.WordTiming]:
    """Word timings on the utterance's bytes: `WordTiming`s as they are, and (word, start_s,
    end_s) found in the utterance after the previous one (left out when not found), at most
    128, as speech-replay finds a dataset's."""
    text = utterance.encode("utf-8")
    out: List[wire.WordTiming] = []
    at = 0
    for w in words:
        if len(out) == wire.MAX_WORDS:
            break
        if isinstance(w, wire.WordTiming):
            out.append(w)
            at = max(at, w.end_byte)
            continue
        word, start, end = w
        raw = word.encode("utf-8")
        i = text.find(raw, at)
        if i < 0:
            continue
        out.append(wire.WordTiming(i, i + len(raw), float(start), float(max(end, start))))
        at = i + len(raw)
    return out


class Listener:
    """Reads one topic (`decisions` by default, any topic by name) of pipeline `namespace`,
    yielding validated `poserefer.wire` messages.

    On iceoryx2 it is the node `poserefer/<ns>/<stage>` (default `py-listener-<pid>`); its
    subscriber attaches when it is made and a background thread answers new publishers'
    hellos with its attach slot and waits on `.../wake` (no busy polling), taking samples into
    a bounded queue (a full queue holds a reliable publisher back, nothing is dropped). On
    Zenoh it is a peer or a client (`mode`), with a liveliness token only if `announce`.

    A message that does not decode is counted (`decode_errors`, `last_error`) and logged, and
    the next one is read; with `raise_errors=True` `recv` raises it instead."""

    QUEUE = 256

    def __init__(
        self,
        namespace: str,
        topic: str = "decisions",
        transport: str = IOX,
        *,
        stage: Optional[str] = None,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        tls=None,
        lowlatency: Optional[bool] = None,
        announce: bool = False,
        raise_errors: bool = False,
        mode: str = "peer",
    ):
        self.topic = pl.topic(topic)
        self.stage = stage or f"py-listener-{os.getpid()}"
        self.raise_errors = raise_errors
        self.decode_errors = 0
        self.received = 0
        self.last_error: Optional[wire.WireError] = None
        self._t = _transport(
            transport, namespace, self.stage, connect=connect, listen=listen, tls=tls, lowlatency=lowlatency,
            announce=announce, mode=mode,
        )
        self._sub = self._t.subscriber(self.topic)
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._queue: Optional["queue.Queue[bytes]"] = None
        if transport == IOX:
            self._queue = queue.Queue(self.QUEUE)
            self._thread = threading.Thread(target=self._pump, name=f"poserefer-listen-{topic}", daemon=True)
            self._thread.start()

    @property
    def transport(self):
        return self._t

    def _pump(self) -> None:
        """iceoryx2: take samples into the queue, and answer hellos even while it is full."""
        sub, q = self._sub, self._queue
        pending: Optional[bytes] = None
        while not self._stop.is_set():
            try:
                if pending is None:
                    pending = sub.take()
                if pending is not None:
                    try:
                        q.put(pending, timeout=0.02)
                        pending = None
                        continue
                    except queue.Full:
                        sub.poll_events(0)
                        continue
                sub.poll_events(0.1)
            except Exception as e:  # pragma: no cover - the port went away
                if not self._stop.is_set():
                    log.warning("%s: receiving failed: %r", self.topic.name, e)
                return

    def _next_bytes(self, timeout: Optional[float]) -> Optional[bytes]:
        if self._queue is None:
            return self._sub.recv(timeout)
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def recv(self, timeout: Optional[float] = None):
        """The next valid message, waiting up to `timeout` seconds (None: until one comes);
        None on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            b = self._next_bytes(left)
            if b is None:
                return None
            try:
                m = self.topic.message.decode(b)
            except wire.WireError as e:
                self.decode_errors += 1
                self.last_error = e
                if self.raise_errors:
                    raise
                if self.decode_errors == 1 or self.decode_errors % 100 == 0:
                    log.warning("%s: skipped an invalid message (%d so far): %s", self.topic.name,
                                self.decode_errors, e)
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            self.received += 1
            return m

    def __iter__(self) -> Iterator[wire.Message]:
        while not self._stop.is_set():
            m = self.recv(0.2)
            if m is not None:
                yield m

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sub is not None:
            self._sub.close()
            self._sub = None
        self._t.close()

    def __enter__(self) -> "Listener":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
