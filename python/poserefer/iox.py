"""The pipeline's topics on iceoryx2 (one host), through iceoryx2's own Python binding.

The ports here join the very services the Rust stages use (`IoxBus` in
`stages/runtime/src/iox.rs`), so they follow its protocol:

- a topic is the publish-subscribe service `poserefer/<ns>/<topic>` whose payload is a ctypes
  structure of the message's exact size and alignment 8, named by the versioned Rust type name
  (iceoryx2 compares name, size and alignment), with the settings of `pipeline.toml`'s
  `[iceoryx2]` (publishers, subscribers, a subscriber buffer of max(64, history), the topic's
  history, safe overflow on lossy and latched topics);
- a publisher rings the event service `.../wake` (event id 0) after each send;
- on a reliable topic a publisher holds back on a full queue (`RetryUntilDelivered`) and, when
  made, rings its subscribers with a hello (event id 3 on `.../wake`) and waits, at most
  `settle_ms`, for as many answers on `.../attached` as the service has subscribers; a
  subscriber attaches as soon as it is made and answers each hello with its attach slot;
- a publisher of a topic with history serves it to late subscribers: a thread waits on
  `.../latch`, and on a request (event id 1) updates the publisher's connections (which hands
  the history over) and rings `.../wake`.

The Rust ports are `ipc_threadsafe` services, the same shared-memory layout as the binding's
`ServiceType.Ipc` (they differ only in the lock around a port inside its process).

What the binding does not offer, and what it means here: it cannot list a service's
subscribers, so a new publisher counts answers rather than matching them; and it takes no
back-pressure handler, so a publisher held back by the full queue of a reader that was killed
waits until that reader's node is cleaned up (the launcher's liveness check does it; so does
`IoxTransport.stages()`), where a Rust publisher looks for dead readers itself.
"""

from __future__ import annotations

import ctypes
import logging
import threading
import time
from typing import Dict, List, Optional, Tuple, Type

try:
    import iceoryx2 as iox
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "poserefer's iceoryx2 transport needs the iceoryx2 package (0.10): "
        "pip install './python[iceoryx2]'"
    ) from e

from . import pipeline as pl
from . import wire

log = logging.getLogger("poserefer.iox")

_PAYLOADS: Dict[str, type] = {}
# How long a port waits for a service that another process is still creating.
CREATION_PATIENCE_S = 10.0


def payload_type(message: Type[wire.Message]) -> type:
    """The ctypes structure iceoryx2 carries for `message`: its exact size, alignment 8 (as
    every wire type), and `type_name()` the versioned Rust type name."""
    cls = _PAYLOADS.get(message.TYPE_NAME)
    if cls is None:
        if message.SIZE % 8:
            raise ValueError(f"{message.TYPE_NAME}: {message.SIZE} bytes is not a multiple of 8")
        name = message.TYPE_NAME

        cls = type(
            f"{message.__name__}Payload",
            (ctypes.Structure,),
            {
                "_fields_": [("words", ctypes.c_uint64 * (message.SIZE // 8))],
                "type_name": staticmethod(lambda: name),
            },
        )
        assert ctypes.sizeof(cls) == message.SIZE and ctypes.alignment(cls) == 8
        _PAYLOADS[name] = cls
    return cls


def _duration(seconds: float) -> "iox.Duration":
    return iox.Duration.from_secs_f64(max(0.0, seconds))


def _in_creation(e: Exception) -> bool:
    s = repr(e)
    return "HangsInCreation" in s or "SystemInFlux" in s


class IoxTransport:
    """A node `poserefer/<ns>/<stage>` (which the stages' liveness checks see) and the ports
    it makes."""

    def __init__(self, namespace: str, stage: str):
        self.names = pl.Names(namespace)
        self.stage = pl.check_name("stage", stage)
        iox.set_log_level_from_env_or(iox.LogLevel.Error)
        self.node = (
            iox.NodeBuilder.new()
            .name(iox.NodeName.new(self.names.iox_node(stage)))
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)
            .create(iox.ServiceType.Ipc)
        )

    # --- services ---------------------------------------------------------------------------

    def pubsub(self, topic: pl.Topic):
        """The topic's publish-subscribe service, opened or created as `IoxBus::pubsub` does."""
        name = self.names.iox_service(topic.name)
        started = time.monotonic()
        while True:
            b = (
                self.node.service_builder(iox.ServiceName.new(name))
                .publish_subscribe(payload_type(topic.message))
                .max_publishers(pl.IOX["max_publishers"])
                .max_subscribers(pl.IOX["max_subscribers"])
                .subscriber_max_buffer_size(max(pl.IOX["subscriber_buffer"], topic.history))
                .history_size(topic.history)
                .enable_safe_overflow(topic.lossy)
            )
            try:
                return b.open_or_create()
            except Exception as e:  # the binding's errors are exceptions of their own types
                if _in_creation(e) and time.monotonic() - started < CREATION_PATIENCE_S:
                    time.sleep(0.02)
                    continue
                raise RuntimeError(f"open {name} ({topic.type_name}): {e!r}") from e

    def event(self, name: str, max_id: Optional[int] = None):
        b = self.node.service_builder(iox.ServiceName.new(name)).event()
        if max_id is not None:
            b = b.event_id_max_value(max_id)
        return b.open_or_create()

    def attached_events(self, topic: pl.Topic):
        return self.event(self.names.iox_attached(topic.name), pl.ATTACH_SLOTS - 1)

    # --- liveness ---------------------------------------------------------------------------

    def stages(self) -> List[Tuple[str, bool]]:
        """Every node of the namespace as (stage, alive); dead ones are cleaned up on the way
        (which disconnects their ports, as `IoxBus::stages`)."""
        prefix = self.names.iox_node_prefix()
        out, dead = [], []
        for state in iox.Node.list(iox.ServiceType.Ipc, self.node.config):
            alive = isinstance(state, iox.NodeState.Alive)
            if not (alive or isinstance(state, iox.NodeState.Dead)):
                continue
            view = state._0
            details = view.details
            if details is None:
                continue
            name = details.name.as_str()
            if name.startswith(prefix):
                out.append((name[len(prefix):], alive))
                if not alive:
                    dead.append(view)
        for view in dead:
            try:
                view.try_remove_stale_resources()
            except Exception as e:  # pragma: no cover - another process may clean it first
                log.warning("could not clean up a dead iceoryx2 node: %r", e)
        return out

    def alive_stages(self) -> List[str]:
        return sorted({s for s, alive in self.stages() if alive})

    # --- ports ------------------------------------------------------------------------------

    def publisher(self, topic: pl.Topic) -> "IoxPublisher":
        return IoxPublisher(self, topic)

    def subscriber(self, topic: pl.Topic) -> "IoxSubscriber":
        return IoxSubscriber(self, topic)

    def close(self) -> None:
        self.node = None


class _Latch(threading.Thread):
    """A publisher's latch: on each request on `.../latch`, update the connections (which
    hands the history to a new subscriber) and ring `.../wake`. Stopped by its own flag, as
    the Rust latch thread (the latch service is shared by every publisher of the topic)."""

    LOOK_S = 0.1

    def __init__(self, events, publisher, wake, topic: str):
        super().__init__(name=f"iox-latch-{topic}", daemon=True)
        self._listener = events.listener_builder().create()
        self._stop_notifier = events.notifier_builder().default_event_id(
            iox.EventId.new(pl.EVENT_LATCH_STOP)).create()
        self._publisher = publisher
        self._wake = wake
        self._lock = threading.Lock()
        self._stopping = threading.Event()

    def run(self) -> None:
        while not self._stopping.is_set():
            try:
                requests = self._listener.timed_wait(_duration(self.LOOK_S))
            except iox.ListenerWaitError:  # a signal: the owner stops this thread by its flag
                continue
            except Exception as e:  # pragma: no cover
                log.warning("latch listener failed: %r", e)
                return
            if not requests or self._stopping.is_set():
                continue
            try:
                self._publisher.update_connections()
                self._wake.notify()
            except Exception as e:  # pragma: no cover
                log.warning("latch: %r", e)

    def stop(self) -> None:
        self._stopping.set()
        try:
            self._stop_notifier.notify()
        except Exception:  # pragma: no cover
            pass
        self.join(timeout=2.0)
        self._listener.delete()
        self._stop_notifier.delete()


class IoxPublisher:
    """Sends one topic's messages (wire bytes) through loaned shared-memory samples."""

    def __init__(self, t: IoxTransport, topic: pl.Topic):
        self.topic = topic
        self._service = t.pubsub(topic)
        b = self._service.publisher_builder()
        if topic.reliable:
            b = b.backpressure_strategy(iox.BackpressureStrategy.RetryUntilDelivered)
        self._publisher = b.create()
        self._notifier = (
            t.event(t.names.iox_wake(topic.name))
            .notifier_builder()
            .default_event_id(iox.EventId.new(pl.EVENT_DATA))
            .create()
        )
        self._latch: Optional[_Latch] = None
        if topic.history > 0:
            self._latch = _Latch(t.event(t.names.iox_latch(topic.name)), self._publisher, self._notifier, topic.name)
            self._latch.start()
        # The handshake's outcome: the subscribers greeted and how many did not answer.
        self.greeting: Optional[Dict[str, int]] = None
        if topic.reliable:
            self.greeting = self._greet(t)
            if self.greeting["unanswered"]:
                log.debug("%s: %d subscribers did not answer in time; sending anyway", topic.name,
                          self.greeting["unanswered"])

    def _greet(self, t: IoxTransport) -> Dict[str, int]:
        """`IoxBus::greet_subscribers`: clean dead readers up, connect, ring hello, wait up to
        `settle_ms` for an answer from each subscriber; how many there were and how many did
        not answer."""
        answers = t.attached_events(self.topic).listener_builder().create()
        try:
            t.stages()  # a killed reader never answers: clean it up first
            self._publisher.update_connections()
            self._notifier.notify_with_custom_event_id(iox.EventId.new(pl.EVENT_HELLO))
            want = self._service.dynamic_config.number_of_subscribers
            slots = set()
            deadline = time.monotonic() + pl.IOX["settle_ms"] / 1000.0
            while len(slots) < want:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                try:
                    for a in answers.timed_wait(_duration(left)):
                        slots.add(a.id.as_value)
                except iox.ListenerWaitError:
                    continue
            return {"subscribers": want, "unanswered": max(0, want - len(slots))}
        finally:
            answers.delete()

    def subscribers(self) -> int:
        """How many subscribers the topic's service has now."""
        return self._service.dynamic_config.number_of_subscribers

    def send(self, payload: bytes) -> None:
        """Sends one message's bytes (exactly the type's size) and rings `.../wake`. On a
        reliable topic this waits while a subscriber's queue is full."""
        if len(payload) != self.topic.size:
            raise ValueError(f"{self.topic.name}: {len(payload)} bytes, the message is {self.topic.size}")
        sample = self._publisher.loan_uninit()
        ctypes.memmove(sample.payload_ptr, payload, self.topic.size)
        sample.assume_init().send()
        self._notifier.notify()

    def close(self) -> None:
        if self._latch is not None:
            self._latch.stop()
            self._latch = None
        if self._publisher is not None:
            self._publisher.delete()
            self._notifier.delete()
            self._publisher = None


class IoxSubscriber:
    """Receives one topic's messages (wire bytes, copied out of the sample), sleeping on
    `.../wake` between them and answering new publishers' hellos."""

    def __init__(self, t: IoxTransport, topic: pl.Topic):
        self.topic = topic
        service = t.pubsub(topic)
        b = service.subscriber_builder().buffer_size(max(pl.IOX["subscriber_buffer"], topic.history))
        if topic.history > 0:
            b = b.history_request(topic.history)
        self._subscriber = b.create()
        # Attach to the publishers already there now (the binding's `has_samples` updates the
        # connections), not at the first receive: a publisher at full speed would drop till then.
        self._subscriber.has_samples()
        self._answer = None
        if topic.reliable:
            notifier = t.attached_events(topic).notifier_builder().create()
            self._answer = (notifier, iox.EventId.new(pl.attach_slot(self._subscriber.id.value)))
        self._listener = t.event(t.names.iox_wake(topic.name)).listener_builder().create()
        if topic.history > 0:
            # Ring the latch: running publishers hand their history over.
            n = (
                t.event(t.names.iox_latch(topic.name))
                .notifier_builder()
                .default_event_id(iox.EventId.new(pl.EVENT_LATCH_REQUEST))
                .create()
            )
            n.notify()
            n.delete()

    @property
    def attach_slot(self) -> Optional[int]:
        return None if self._answer is None else self._answer[1].as_value

    def _answer_hello(self) -> None:
        if self._answer is not None:
            self._subscriber.has_samples()  # attaches to the new publisher
            self._answer[0].notify_with_custom_event_id(self._answer[1])

    def take(self) -> Optional[bytes]:
        """The next message's bytes if one is there, without waiting."""
        sample = self._subscriber.receive()
        if sample is None:
            return None
        try:
            return ctypes.string_at(sample.payload_ptr, self.topic.size)
        finally:
            sample.delete()

    def poll_events(self, timeout: float) -> None:
        """Waits up to `timeout` on `.../wake` (0: just looks), answering hellos."""
        try:
            if timeout <= 0:
                events = self._listener.try_wait()
            else:
                events = self._listener.timed_wait(_duration(timeout))
        except iox.ListenerWaitError:  # a signal came: the caller looks again
            return
        if any(a.id.as_value == pl.EVENT_HELLO for a in events):
            self._answer_hello()

    def recv(self, timeout: Optional[float]) -> Optional[bytes]:
        """The next message's bytes, waiting up to `timeout` seconds (None: forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            b = self.take()
            if b is not None:
                return b
            left = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
            if left <= 0:
                return None
            self.poll_events(left)

    def close(self) -> None:
        if self._subscriber is not None:
            self._listener.delete()
            if self._answer is not None:
                self._answer[0].delete()
            self._subscriber.delete()
            self._subscriber = None
