"""What a lossless output to another machine keeps so that an outage of the link loses nothing.

While no consumer in another process is matched (the link is down: Zenoh notices a cut
connection at once and reconnects by itself, measured about 1 s after the link is back), a
lossless output queues its messages here instead of publishing them into nothing, and
publishes them in order once the link is back. Messages published just before the cut may
have died in flight (in a proxy or the socket buffers; up to Zenoh's 10 s lease on a link that
goes silent without closing), so the last `REPLAY_S` seconds of published messages are kept as
well and published again, marked `replay`: the consumer drops those it already took without
counting them as rejected (`runtime.screen`).

Memory is bounded: the replay window and the backlog together hold at most `budget` bytes of
message arrays (`BUDGET_BYTES`, 64 MB). Past it the replay window gives way first; a backlog
that alone fills the budget makes the producer wait, which is a lossless link's back-pressure.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rvdslam.runtime.messages import Message

REPLAY_S = 10.0  # Zenoh's default lease: a silent link is declared dead within it
BUDGET_BYTES = 64 * 2**20
_OVERHEAD = 256  # header and scalars of one message, roughly
_POLL_S = 0.05


def message_bytes(msg: Message) -> int:
    """What keeping `msg` costs: its arrays plus a small overhead."""
    arrays = (v.nbytes for v in vars(msg).values() if isinstance(v, np.ndarray))
    return _OVERHEAD + sum(arrays)


@dataclass
class _Kept:
    msg: Message
    meta: dict[str, Any]
    size: int
    at: float = 0.0  # when it was published (monotonic)


class Backlog:
    """The remote side of one lossless output whose links may go down for a while.

    `publish(msg, meta)` puts one message on the wire; `matched()` says whether a consumer in
    another process is reachable now. Called from the producing node's thread only, except
    `close()`.
    """

    def __init__(
        self,
        publish: Callable[[Message, dict[str, Any]], None],
        matched: Callable[[], bool],
        budget: int = BUDGET_BYTES,
    ) -> None:
        self._publish, self._matched, self.budget = publish, matched, budget
        self._replay: deque[_Kept] = deque()
        self._waiting: deque[_Kept] = deque()
        self._bytes = 0
        self._closed = False
        self._down = False
        self.peak_bytes = 0
        self.outages = 0  # how many times the link was found down
        self.held = 0  # messages published late, after waiting for the link (replays too)

    def send(self, msg: Message, meta: dict[str, Any]) -> None:
        """Publish now if the link is up (after what waited), else keep it for later."""
        item = _Kept(msg, meta, message_bytes(msg))
        if not self._matched():
            self._go_down()
            self._make_room(item.size)  # returns early if the link comes back meanwhile
        if self._matched():
            self._down = False
            self._flush()
            self._publish_one(item)
        else:
            self._waiting.append(item)
            self._bytes += item.size
        self.peak_bytes = max(self.peak_bytes, self._bytes)

    def drain(self) -> None:
        """Wait until every kept message is published (before the end of stream), or closed."""
        while self._waiting and not self._closed:
            if self._matched():
                self._flush()
            else:
                time.sleep(_POLL_S)

    def close(self) -> None:
        """Give the link up: a waiting producer goes on, what waits is counted undelivered."""
        self._closed = True

    def stats(self) -> dict[str, int]:
        return {
            "outages": self.outages,
            "held": self.held,
            # what the link never carried because it was given up (0 while it is not)
            "undelivered": len(self._waiting) if self._closed else 0,
            "peak_kept_bytes": self.peak_bytes,
        }

    def _go_down(self) -> None:
        """The link was just found down: what it carried last may be lost, so send it again."""
        if self._down:
            return
        self._down = True
        self.outages += 1
        while self._replay:
            kept = self._replay.pop()
            kept.meta = {**kept.meta, "replay": True}
            self._waiting.appendleft(kept)

    def _make_room(self, size: int) -> None:
        """Drop replay copies, then wait for the link, until `size` more bytes fit."""
        while self._bytes + size > self.budget and not self._closed and not self._matched():
            if self._waiting and self._waiting[0].meta.get("replay"):
                self._bytes -= self._waiting.popleft().size
            elif not self._waiting:
                return  # one message bigger than the budget: kept all the same
            else:
                time.sleep(_POLL_S)

    def _flush(self) -> None:
        while self._waiting and not self._closed:
            item = self._waiting.popleft()
            self._bytes -= item.size
            self.held += 1
            self._publish_one(item)

    def _publish_one(self, item: _Kept) -> None:
        self._publish(item.msg, item.meta)
        item.at = time.monotonic()
        self._replay.append(item)
        self._bytes += item.size
        horizon = item.at - REPLAY_S
        while self._replay and (self._replay[0].at < horizon or self._bytes > self.budget):
            self._bytes -= self._replay.popleft().size
