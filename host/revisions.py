"""The parameter set of every revision a recording sees: fetched from the target as it appears.

A target's ``revision`` channel counts its parameter-set revisions (a deploy or a live
``hbox set`` makes a new one; they only grow while the target runs). :class:`SetFetcher`
watches the revisions in the batches a recorder stores and, for each new one, asks the
target for the set in force (``params`` query, :meth:`HostClient.get_params
<hapticbox.host.client.HostClient.get_params>`) on a thread of its own, so neither the
telemetry callback nor the recorder's loop waits on the network. What it learns goes to
``store(revision, toml, unknown)``:

* the reply's own revision with its TOML (the set in force when the query arrived);
* a revision that was replaced before its query arrived (the reply names a later one), or
  whose query failed (timeout, the target gone), as unknown, with the reason; the fetch never
  raises. A revision the reply names before the batches show it is not fetched again.

Revision r's set is the one a plot's caption compares with r's predecessor
(:func:`hapticbox.host.plots.revision_notes`).
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable, Iterable
from typing import Final, Protocol

import numpy as np
import numpy.typing as npt
from hapticbox.common.errors import HapticBoxError

#: how long :meth:`SetFetcher.close` waits for the fetches still queued, s
CLOSE_TIMEOUT: Final = 5.0


class _Params(Protocol):
    """What a params answer carries (:class:`~hapticbox.common.messages.ParamsMessage`)."""

    @property
    def revision(self) -> int: ...

    @property
    def toml(self) -> str: ...


#: where a fetch's outcome goes: revision, its TOML (None: unknown), why it is unknown
Store = Callable[[int, str | None, str], None]


class SetFetcher:
    """Fetches the set of each new revision (module docstring). Thread-safe.

    Args:
        fetch: the target's params query (raises :class:`HapticBoxError` on failure).
        store: receives ``(revision, toml or None, why unknown)``.
        known: the revisions whose sets the recording already holds (the one at its start).
    """

    def __init__(self, fetch: Callable[[], _Params], store: Store, known: Iterable[int] = ()) -> None:
        self._fetch = fetch
        self._store = store
        self._lock = threading.Lock()
        self._given = {int(r) for r in known}
        self._known: set[int] = set(self._given)  # held, stored, or queued for a fetch
        self._high = max(self._known, default=-1)
        self._queue: queue.SimpleQueue[int | None] = queue.SimpleQueue()
        self._idle = threading.Event()
        self._idle.set()
        self._pending = 0
        self._closed = False  # close() ran: late answers are dropped
        #: revisions stored with their set, and those stored as unknown
        self.fetched: list[int] = []
        self.unknown: list[int] = []
        self._thread = threading.Thread(target=self._run, name="set-fetcher", daemon=True)
        self._thread.start()

    def saw(self, revisions: npt.ArrayLike) -> None:
        """Note the ``revision`` channel of a stored batch; queues a fetch for each new one.

        Cheap (a maximum, a comparison) while the revision does not change."""
        rev = np.asarray(revisions, dtype=np.float64).reshape(-1)
        rev = rev[np.isfinite(rev)]
        if not len(rev) or float(rev.max()) <= self._high:
            return
        with self._lock:
            for r in (int(v) for v in np.unique(rev[rev > self._high])):
                if r not in self._known:
                    self._known.add(r)
                    self._pending += 1
                    self._idle.clear()
                    self._queue.put(r)
            self._high = max(self._high, int(rev.max()))

    def _run(self) -> None:
        while (r := self._queue.get()) is not None:
            try:
                self._one(r)
            finally:
                with self._lock:
                    self._pending -= 1
                    if self._pending == 0:
                        self._idle.set()

    def _one(self, revision: int) -> None:
        with self._lock:
            if revision in self.fetched:  # an earlier reply already named it
                return
        try:
            msg = self._fetch()
        except HapticBoxError as e:
            self._put(revision, None, f"the fetch failed: {' '.join(str(e).split())}")
            return
        got = int(msg.revision)
        with self._lock:
            new = got not in self.fetched
            self._known.add(got)
        if new:
            self._put(got, msg.toml, "")
        if got != revision:
            why = (
                f"replaced before it could be fetched (the target answered with revision {got})"
                if got > revision
                else f"the target answered with revision {got} (was it restarted?)"
            )
            self._put(revision, None, why)

    def _put(self, revision: int, toml: str | None, why: str, *, closing: bool = False) -> None:
        with self._lock:
            # after close() gave up on a fetch, its late answer is dropped: each revision is
            # stored once, and nothing reaches the store after the recording ended
            if self._closed and not closing:
                return
            (self.fetched if toml is not None else self.unknown).append(revision)
        # a recorder that stopped (a write error it reports itself) has nowhere to keep it
        with contextlib.suppress(HapticBoxError):
            self._store(revision, toml, why)

    def close(self, timeout: float = CLOSE_TIMEOUT) -> bool:
        """Wait (at most ``timeout`` s) for the fetches still queued, then stop; True if none was
        left. A revision whose fetch did not end in time is stored as unknown."""
        done = self._idle.wait(timeout)
        self._queue.put(None)
        self._thread.join(0.1 if not done else timeout)
        with self._lock:
            self._closed = True
            left = sorted(self._known - self._given - set(self.fetched) - set(self.unknown))
        if not done:
            for r in left:
                self._put(r, None, f"its fetch had not ended {timeout:g} s after the recording", closing=True)
        return done
