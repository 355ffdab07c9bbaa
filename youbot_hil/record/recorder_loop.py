"""The recorder's one thread: CAN frames, Zenoh samples, status queries and chunk flushes, in turns.

Apart from the process (``recorder``) because it is the part with timing: the inbox that Zenoh's
thread fills, bounded in bytes, the turns that keep a flood on one side from starving the other,
the watch for a lost CAN bus and its reopening, and the bounded drain after a stop request.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from types import FrameType
from typing import Final

import can
import structlog
import zenoh

from youbot_hil.infra.canbus import BatchReceiver, batch_receiver, open_bus
from youbot_hil.infra.events import EventLog
from youbot_hil.infra.zenoh_session import json_encoding
from youbot_hil.record.channel_writer import Recorder, WallClock
from youbot_hil.record.record_options import RecordOptions
from youbot_hil.record.schemas import CAN_TOPIC, RecorderStatus, schema_name
from youbot_hil.record.sink import McapSink

log = structlog.get_logger("youbot_hil.record")

POLL_S: Final = 0.01  #: longest wait for a CAN frame before the Zenoh ring is drained again
#: while frames keep coming, one turn every PACE_S takes all that arrived since the last: the recorder keeps no
#: deadline, and waking at every burst of the bus (5-6 a cycle at 200 Hz) cost more than the frames themselves;
#: the kernel holds the 10 ms meanwhile (about 60 frames, 3 KB at 200 Hz: a SocketCAN queue holds hundreds)
PACE_S: Final = 0.01
ITEM_OVERHEAD: Final = 256  #: what a held sample costs besides its payload (key, encoding, Python objects)
FRAMES_PER_TURN: Final = 2000  #: CAN frames read in a row before the Zenoh samples get their turn
SAMPLES_PER_TURN: Final = 5000  #: Zenoh samples written in a row before the CAN frames get their turn
STOP_DRAIN_S: Final = 0.2  #: after a stop request, how long to go on writing what keeps coming...
STOP_QUIET_S: Final = 0.05  #: ... unless nothing came for this long
DEAD_SPINS: Final = 50  #: empty waits in a row spent on the CPU: the bus connection is gone
REOPEN_S: Final = 1.0  #: how often to try a lost bus again

_STATUS_ENCODING: Final = json_encoding(schema_name(RecorderStatus))


class StopRequest:
    """SIGTERM/SIGINT handler: asks the loop to finish."""

    requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True


class Inbox:
    """Zenoh samples waiting for the recorder's loop, bounded in bytes, with the drops counted.

    Filled by a callback on Zenoh's thread, which the daemon's loop avoids (it would take the GIL at
    the sender's pace) but the recorder can afford: it keeps no deadline, and only a callback can
    bound the bytes held (a RingChannel counts samples, and a sender can make each one 128 KiB)
    and count exactly what it had to drop. The callback must be direct
    (``zenoh.handlers.Callback(inbox, indirect=False)``): zenoh-python's default hands each sample to a
    Python thread of its own through a queue with no bound, in front of this one, where a flood
    piled up 10-15 MB before the inbox saw it.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._q: deque[tuple[str, bytes, str, bool]] = deque()
        self._lock = threading.Lock()
        self.bytes = 0
        self.dropped = 0  #: samples refused because the inbox was full

    def __call__(self, sample: zenoh.Sample) -> None:
        """On Zenoh's thread: keep the sample if it fits."""
        size = len(sample.payload) + ITEM_OVERHEAD
        with self._lock:
            if self.bytes + size > self.max_bytes:
                self.dropped += 1
                return
            self.bytes += size
        item = (
            str(sample.key_expr),
            sample.payload.to_bytes(),
            str(sample.encoding),
            sample.kind == zenoh.SampleKind.PUT,
        )
        self._q.append(item)

    def pop(self) -> tuple[str, bytes, str, bool] | None:
        """The oldest sample, or None."""
        try:
            item = self._q.popleft()
        except IndexError:
            return None
        with self._lock:
            self.bytes -= len(item[1]) + ITEM_OVERHEAD
        return item


class RecorderLoop:
    """The recorder's one thread: CAN frames, Zenoh samples, status queries, chunk flushes."""

    def __init__(
        self,
        rec: Recorder,
        sink: McapSink,
        inbox: Inbox,
        status: zenoh.Queryable[zenoh.handlers.Handler[zenoh.Query]],
        bus: can.BusABC | None,
        events: EventLog,
        opts: RecordOptions,
    ) -> None:
        self.rec = rec
        self._sink = sink
        self._inbox = inbox
        self._status = status
        self._dropped_reported = 0
        self._dropped_at = 0.0
        self._bus = bus
        self._receive: BatchReceiver | None = None if bus is None else batch_receiver(bus)
        self._events = events
        self._opts = opts
        self._clock = WallClock()
        self._spins = 0  #: waits in a row that burnt the CPU instead of sleeping
        self._reopen_at = 0.0

    def run(self, stop: StopRequest) -> None:
        """Until a stop request, then for at most STOP_DRAIN_S more (until STOP_QUIET_S without anything
        new), to write what already arrived."""
        chunk_ns = int(self._opts.chunk_s * 1e9)
        next_flush = time.monotonic_ns() + chunk_ns
        busy = False
        drain_until: float | None = None
        last_got = time.monotonic()
        while True:
            turn = time.monotonic()
            if stop.requested and drain_until is None:
                drain_until = turn + STOP_DRAIN_S
            frames = self._frames(0.0 if busy or drain_until else POLL_S)
            samples = self._samples()
            busy = frames + samples > 0
            self._answer_status()
            if time.monotonic_ns() >= next_flush:
                index = self._sink.index
                self._sink.flush()
                next_flush = time.monotonic_ns() + chunk_ns
                if self._sink.index != index:  # no event: it would be recorded, and split the file again
                    log.info("recording split", file=str(self._sink.path), part=self._sink.index)
            now = time.monotonic()
            if busy:
                last_got = now
                # paced while the bus talks (PACE_S); at once again when a turn could not take everything
                if drain_until is None and frames < FRAMES_PER_TURN and samples < SAMPLES_PER_TURN:
                    time.sleep(max(0.0, turn + PACE_S - now))
            elif drain_until is not None:
                time.sleep(0.005)  # the last samples are delivered by Zenoh's thread
            if drain_until is not None and (now - last_got > STOP_QUIET_S or now > drain_until):
                return

    def _frames(self, wait_s: float) -> int:
        receive = self._receive
        if receive is None:
            self._reopen()
            if wait_s:
                time.sleep(wait_s)
            return 0
        n = 0
        try:
            cpu = time.thread_time()
            # every frame of a read at once where the bus can (the hub's): a Python call and BusABC.recv's
            # bookkeeping per frame were a fifth of the recorder's CPU
            msgs = receive(wait_s)
            if not msgs and wait_s:
                # python-can's socketcand client reports a closed connection (the hub drops a client
                # that falls too far behind) by spinning through every wait instead of sleeping in it
                self._spins = self._spins + 1 if time.thread_time() - cpu > wait_s / 2 else 0
                if self._spins >= DEAD_SPINS:
                    self._lost("the connection to the bus closed")
            while msgs:
                self.rec.frames(msgs, self._clock.now_ns())
                n += len(msgs)
                if n >= FRAMES_PER_TURN:
                    break
                msgs = receive(0.0)
        except can.CanError as err:
            self._lost(str(err))
        return n

    def _lost(self, reason: str) -> None:
        """Keep recording Zenoh, say from when CAN is missing, and try the bus again every REOPEN_S."""
        self._events.put("fault", "CAN bus lost: recording Zenoh only", reason=reason, detail={"bus": self._opts.can})
        if self._bus is not None:
            self._bus.shutdown()
        self._bus = self._receive = None
        self._spins = 0
        self._reopen_at = time.monotonic() + REOPEN_S

    def _reopen(self) -> None:
        if self._opts.can is None or time.monotonic() < self._reopen_at:
            return
        try:
            bus = open_bus(self._opts.can)
        except (can.CanError, OSError, ValueError) as err:
            log.info("CAN bus still lost", bus=self._opts.can, error=str(err))
            self._reopen_at = time.monotonic() + REOPEN_S
            return
        self._bus, self._receive = bus, batch_receiver(bus)
        self._events.put("recovered", "CAN bus back: recording it again", detail={"bus": self._opts.can})

    def _samples(self) -> int:
        n = 0
        now = self._clock.now_ns
        while n < SAMPLES_PER_TURN and (item := self._inbox.pop()) is not None:
            n += 1
            key, payload, encoding, put = item
            self.rec.sample(key, payload, encoding, put, now())
        dropped = self._inbox.dropped
        if dropped > self._dropped_reported and time.monotonic() - self._dropped_at >= 1.0:
            self._events.put(
                "warning",
                f"{dropped - self._dropped_reported} Zenoh samples not recorded: the recorder's inbox was full",
                reason="inbox full",
                detail={"dropped": dropped, "inbox_bytes": self._inbox.max_bytes},
            )
            self._dropped_reported, self._dropped_at = dropped, time.monotonic()
        return n

    def _answer_status(self) -> None:
        while (query := self._status.try_recv()) is not None:
            with query:
                query.reply(query.key_expr, self._status_json(), encoding=_STATUS_ENCODING)

    def _status_json(self) -> bytes:
        rec, sink = self.rec, self._sink
        status = RecorderStatus(
            robot=self._opts.robot,
            stamp=time.time(),
            file=str(sink.path),
            files=[str(p) for p in sink.files],
            samples=rec.samples,
            can_frames=rec.can_frames,
            invalid=rec.invalid,
            messages=sink.total,
            flushed=sink.flushed,
            by_topic={**rec.by_topic, CAN_TOPIC: rec.can_frames},
            dropped=self._inbox.dropped,
            can_lag_max_s=rec.can_lag_max_s,
        )
        return status.model_dump_json().encode()
