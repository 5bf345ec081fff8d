"""The daemon's side of teleoperation: this side's state out, the peer's in, over Zenoh.

A :class:`TeleopLink` belongs to a :class:`~hapticbox.target.service.TargetDaemon` and
its zenoh session. While the set in force names a peer (``teleop.peer``):

* a thread (``hbox-teleop-<id>``, never the loop's) polls the loop's own slot every
  :data:`POLL` s and publishes each new state on ``hbox/<id>/teleop/state`` (without a peer
  it sleeps: a set without teleoperation costs nothing);
* a subscriber on ``hbox/<peer>/teleop/state`` decodes the peer's states (refusing one
  whose rate or units differ from this side's, with an event) and writes the newest into
  the loop's peer slot: directly from zenoh's callback thread when the delay line is
  transparent, else through the delay line, released by the thread (the seqlock takes no
  lock, so the tick never waits for either);
* a liveliness subscriber on ``hbox/<peer>/alive`` lowers the port's link flag when the
  peer's token goes (the loop then ramps its coupling to zero) and raises it when it comes;
* events (kind ``teleop``): the peer lost (no new sample for ``teleop.peer_loss_periods``
  periods, as the loop counts them, or its token gone), back, refused, or e-stopped; a
  peer in e-stop while this side runs e-stops this side too (``on_peer_estop``).

QoS of the state: best effort for the newest value (``CongestionControl.DROP``, express,
priority REAL_TIME): a stale state is worth less than the next one, and the loop counts
a missing one as age.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Collection, MutableSequence
from typing import Any, Final

import zenoh
from hapticbox.common.errors import MessageError
from hapticbox.common.keys import DeviceKeys
from hapticbox.common.params import ParameterSet
from hapticbox.target.teleop.delay import DelayLine
from hapticbox.target.teleop.message import ROTARY_UNITS, decode, encode
from hapticbox.target.teleop.slot import N_FIELDS, PEER_AGE, SAFETY_STATE, SEQ, T, TeleopPort

_log = logging.getLogger(__name__)

#: how often the thread looks at the loop's own slot and the delay line, s
POLL: Final = 0.0005
_ESTOP = 4.0  # SafetyState.ESTOP, as the slot carries it
_RESTART = 1.0  # a peer whose device time goes back by more than this (s) restarted


class TeleopLink:
    """Publish this side's state, take the peer's (see the module doc). Thread-safe."""

    def __init__(
        self,
        session: zenoh.Session,
        device_id: str,
        port: TeleopPort,
        *,
        on_event: Callable[[str], object],
        on_peer_estop: Callable[[str], object],
        poll: float = POLL,
    ) -> None:
        self.device_id = device_id
        self.keys = DeviceKeys(device_id)
        self.port = port
        self._session = session
        self._on_event = on_event
        self._on_peer_estop = on_peer_estop
        self._poll = poll
        self._lock = threading.Lock()  # configure() and close() only: never a callback's or the loop's
        self._subs: list[Any] = []
        self._pub: Any = None
        self.peer = ""
        self.rate = 0.0
        self.n_loss = 1
        self._delay: DelayLine[list[float]] = DelayLine()
        self._inbox: queue.SimpleQueue[tuple[float, list[float]]] = queue.SimpleQueue()
        self._rx: MutableSequence[float] = [math.nan] * N_FIELDS  # decode buffer (one callback at a time)
        self._peer_t = -math.inf  # device time of the newest peer state written
        self._peer_state = math.nan
        self._seen_peer = False
        self._lost_said = False
        self._refused_said = ""
        self._revoked: frozenset[str] = frozenset()  # peers never coupled to (refuse_peers)
        #: counters: states published, peer states taken, refused (rate, units), undecodable
        self.sent = 0
        self.received = 0
        self.refused = 0
        self.bad = 0
        self._stop = threading.Event()
        self._active = threading.Event()  # a peer is configured: the thread polls; else it sleeps
        self._thread = threading.Thread(target=self._run, name=f"hbox-teleop-{device_id}", daemon=True)
        self._thread.start()

    # --- configuration (a deploy) -----------------------------------------------------
    def configure(self, pset: ParameterSet) -> None:
        """Take the set in force: its peer (subscriptions re-declared when it changed), rate,
        peer-loss periods and delay line."""
        tp = pset.teleop
        with self._lock:
            self.rate = pset.loop.rate
            self.n_loss = tp.peer_loss_periods
            self._delay = DelayLine(tp.delay, tp.jitter, tp.loss, tp.seed)
            if tp.peer == self.peer:
                return
            self._undeclare()
            self.peer = tp.peer
            self._peer_t = -math.inf
            self._peer_state = math.nan
            self._seen_peer = False
            self._lost_said = False
            self._refused_said = ""
            if not tp.peer:
                self._active.clear()
                self.port.set_link(True)
                return
            peer_keys = DeviceKeys(tp.peer)
            s = self._session
            self.port.set_link(False)  # up once the peer's token is seen
            self._pub = s.declare_publisher(
                self.keys.teleop_state,
                encoding=zenoh.Encoding("application/msgpack"),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._subs.append(s.declare_subscriber(peer_keys.teleop_state, self._on_state))
            self._subs.append(
                s.liveliness().declare_subscriber(peer_keys.alive, self._on_alive, history=True)
            )
            self._active.set()

    def refuse_peers(self, names: Collection[str]) -> None:
        """Never couple to these targets (their certificates are revoked: the node calls this
        from the access control's deny list, so a revoked peer's states are refused here even
        when a router in front of this target still forwards them). Their states count in
        ``refused``, with one event; their liveliness token never raises the link."""
        self._revoked = frozenset(names)
        if self.peer in self._revoked:
            self.port.set_link(False)

    def _undeclare(self) -> None:
        for obj in [*self._subs, self._pub]:
            if obj is not None:
                with contextlib.suppress(Exception):
                    obj.undeclare()
        self._subs = []
        self._pub = None

    def close(self) -> None:
        """Stop the thread and withdraw the publisher and subscribers. Idempotent."""
        self._stop.set()
        self._active.set()  # wake the thread to see the stop
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(2.0)
        with self._lock:
            self._undeclare()
            self.peer = ""
            self.port = TeleopPort()  # let go of the loop's segment (it is unmapped after this)

    # --- zenoh's threads -------------------------------------------------------------
    def _event(self, text: str) -> None:
        try:
            self._on_event(text)
        except Exception:
            _log.exception("teleop event failed")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        peer = self.peer
        if peer in self._revoked:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            self.port.set_link(False)
            self._event(f"teleop: peer {peer} lost: its liveliness token went away (coupling ramps to zero)")
        else:
            self.port.set_link(True)

    def _on_state(self, sample: zenoh.Sample) -> None:
        if self.peer in self._revoked:
            self.refused += 1
            if self._refused_said != "revoked":
                self._refused_said = "revoked"
                self._event(f"teleop: peer {self.peer} refused: its certificate is revoked; no coupling")
            return
        try:
            rate, units = decode(sample.payload.to_bytes(), self._rx)
        except MessageError as e:
            self.bad += 1
            _log.debug("teleop: %s", e)
            return
        if rate != self.rate or units != ROTARY_UNITS:
            self.refused += 1
            why = (
                f"its loop rate {rate:g} Hz differs from this side's {self.rate:g} Hz"
                if rate != self.rate
                else f"its device units {units!r} differ from this side's {ROTARY_UNITS!r}"
            )
            if why != self._refused_said:
                self._refused_said = why
                self._event(f"teleop: peer {self.peer} refused: {why}; no coupling")
            return
        state = self._rx[SAFETY_STATE]
        if state == _ESTOP and self._peer_state != _ESTOP:
            self._on_peer_estop(self.peer)  # at once, whatever the delay line does
        self._peer_state = state
        self._seen_peer = True
        delay = self._delay
        if delay.transparent:
            self._write_peer(self._rx)
        else:
            self._inbox.put((time.monotonic(), list(self._rx)))

    def _write_peer(self, v: MutableSequence[float]) -> None:
        """The newest peer state into the loop's peer slot (an older one is dropped)."""
        t = v[T]
        if not (t > self._peer_t or t < self._peer_t - _RESTART):
            return
        self._peer_t = t
        slot = self.port.peer
        slot.begin()
        for i in range(N_FIELDS):
            slot.set(i, v[i])
        slot.end()
        self.received += 1

    # --- the thread ------------------------------------------------------------------------
    def _run(self) -> None:
        own: MutableSequence[float] = [math.nan] * N_FIELDS
        last = -1.0
        while not self._stop.wait(self._poll):
            if not self._active.is_set():  # no peer: nothing to publish or deliver (a set without
                self._active.wait(0.5)  # teleoperation costs this target no polling)
                continue
            try:
                last = self._step(own, last)
            except Exception:
                _log.exception("teleop link step failed")

    def _step(self, own: MutableSequence[float], last: float) -> float:
        pub = self._pub
        if pub is None:
            return last
        if self.port.own.read_into(own) and own[SEQ] != last and own[SEQ] >= 0.0:
            last = own[SEQ]
            try:
                pub.put(encode(own, self.rate))
                self.sent += 1
            except Exception:
                _log.debug("teleop: put failed", exc_info=True)
            lost = own[PEER_AGE] >= self.n_loss
            if lost and self._seen_peer and not self._lost_said:
                self._lost_said = True
                self._event(
                    f"teleop: peer {self.peer} lost: no sample for {self.n_loss} periods "
                    "(coupling ramps to zero)"
                )
            elif not lost and self._lost_said:
                self._lost_said = False
                self._event(f"teleop: peer {self.peer} back")
        delay = self._delay
        while True:
            try:
                arrival, item = self._inbox.get_nowait()
            except queue.Empty:
                break
            delay.push(arrival, item)
        if len(delay):
            for item in delay.due(time.monotonic()):
                self._write_peer(item)
        return last
