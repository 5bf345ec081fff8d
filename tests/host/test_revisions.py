"""SetFetcher: one fetch per new revision, off the caller's thread; a failed fetch or a revision
replaced before its fetch is stored as unknown (with why), never raised."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from hapticbox.common.errors import RequestTimeoutError
from hapticbox.host.revisions import SetFetcher


@dataclass
class Params:
    revision: int
    toml: str


class Target:
    """Answers the params query with the revision in force; ``fail`` makes the next one time out."""

    def __init__(self, revision: int) -> None:
        self.revision = revision
        self.fail = False
        self.queries = 0
        self.threads: set[str] = set()

    def fetch(self) -> Params:
        self.queries += 1
        self.threads.add(threading.current_thread().name)
        if self.fail:
            raise RequestTimeoutError("target 'x' did not answer hbox/x/params within 2 s")
        return Params(self.revision, f"rev = {self.revision}")


def test_each_new_revision_is_fetched_once_on_its_own_thread() -> None:
    target = Target(1)
    stored: list[tuple[int, str | None, str]] = []
    f = SetFetcher(target.fetch, lambda r, t, w: stored.append((r, t, w)), known=[1])
    f.saw(np.ones(100))  # the revision at the start: nothing to fetch
    target.revision = 2
    f.saw(np.array([1.0, 2.0, 2.0]))
    f.saw(np.full(50, 2.0))  # the same revision again: no second fetch
    assert f.close()
    assert stored == [(2, "rev = 2", "")]
    assert target.queries == 1
    assert target.threads == {"set-fetcher"}


def test_a_replaced_revision_and_a_failed_fetch_are_unknown() -> None:
    target = Target(4)  # revision 3 was replaced by 4 before its query arrived
    stored: list[tuple[int, str | None, str]] = []
    f = SetFetcher(target.fetch, lambda r, t, w: stored.append((r, t, w)), known=[2])
    f.saw(np.array([2.0, 3.0, 4.0]))
    assert f._idle.wait(30.0)
    target.fail = True
    f.saw(np.array([5.0]))
    assert f.close()
    assert stored[0] == (4, "rev = 4", "")
    assert stored[1][:2] == (3, None)
    assert "replaced before it could be fetched (the target answered with revision 4)" in stored[1][2]
    assert stored[2][:2] == (5, None)
    assert "the fetch failed: target 'x' did not answer" in stored[2][2]
    assert target.queries == 2  # 4 came with 3's answer: never asked for
    assert sorted(f.unknown) == [3, 5]


def test_a_fetch_that_ends_after_close_gave_up_is_stored_once_as_unknown() -> None:
    """close() stores a fetch still running as unknown; its late answer is dropped, never
    stored a second time after the recording ended."""
    release, entered = threading.Event(), threading.Event()

    def slow() -> Params:
        entered.set()
        release.wait(30.0)
        return Params(2, "rev = 2")

    stored: list[tuple[int, str | None, str]] = []
    f = SetFetcher(slow, lambda r, t, w: stored.append((r, t, w)), known=[1])
    f.saw(np.array([2.0]))
    assert entered.wait(30.0)
    assert not f.close(timeout=0.05)  # gave up on revision 2
    release.set()
    f._thread.join(30.0)
    assert not f._thread.is_alive()
    assert [(r, t) for r, t, _ in stored] == [(2, None)]
    assert "had not ended" in stored[0][2]
    assert f.fetched == []
    assert f.unknown == [2]
