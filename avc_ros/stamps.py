"""Message stamps (no rclpy): the conversions between sample times and stamps, and which stamps of a per-sample
stream a consumer takes (the state stream's time base).

A stamp is ``(sec, nanosec)`` (builtin_interfaces/Time) or its integer nanoseconds; a sample time is the core's
float seconds. :func:`ns_of` and :func:`parts_of` convert between the two stamp forms (exact integers; numpy
integer arrays too), :func:`ns_of_time` rounds a sample time to its stamp, :func:`time_of` gives a stamp's
float time.

The plant's sample times advance by one sample period per state; a consumer
(the controller, the identifier) keeps the newest stamp it took as its time
base. A stamp is classified against it:

``new``        later than the base and at most :data:`MAX_AHEAD` s after it: taken, the new base;
``duplicate``  equal to the base (the lockstep plant's retry): answered from cache;
``old``        before the base (out of order): dropped;
``ahead``      more than :data:`MAX_AHEAD` s after the base: refused. No plant skips a second of
               samples (the udp driver ends the run after ``udp_timeout``), so such a stamp is a
               forged or corrupted one; adopting it would make every real state look old and silence
               the consumer for the rest of the run.

Refused stamps are counted by the caller. A time base can still move for good
(a target restarted its clock): :data:`REBASE_AFTER` consecutive refused stamps
that form a stream of their own (each ``new`` relative to the one before) become
the new base, and the result is ``rebased``.
"""

from __future__ import annotations

NEW, DUPLICATE, OLD, AHEAD, REBASED = "new", "duplicate", "old", "ahead", "rebased"

NS_PER_S = 1_000_000_000


def ns_of(sec, nanosec):
    """The integer nanoseconds of a stamp ``(sec, nanosec)`` (ints, or numpy int64 arrays)."""
    return sec * NS_PER_S + nanosec


def parts_of(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a stamp in integer nanoseconds."""
    return divmod(ns, NS_PER_S)


def ns_of_time(t: float) -> int:
    """A sample time (s) as the integer nanoseconds of its message stamp (rounded to the nearest ns)."""
    return int(round(t * 1e9))


def time_of(sec: int, nanosec: int) -> float:
    """The core's float time (s) of a stamp."""
    return sec + nanosec * 1e-9


#: s of sample time: the largest step between consecutive states of one stream.
MAX_AHEAD = 1.0
#: consecutive refused stamps, consistent among themselves, after which they are the new time base.
REBASE_AFTER = 50


class StampGate:
    """The time base of one stream of stamps (ns)."""

    def __init__(self, max_ahead: float = MAX_AHEAD, rebase_after: int = REBASE_AFTER):
        self.max_ahead_ns = int(round(max_ahead * 1e9))
        self.rebase_after = rebase_after
        self.last = None  # the newest stamp taken (ns)
        self._other = None  # (newest, count) of the run of refused stamps that may become the new base
        self.counts = dict(ahead=0, old=0, rebased=0)

    def _follows(self, ns: int, base: int) -> bool:
        return 0 < ns - base <= self.max_ahead_ns

    def classify(self, ns: int) -> str:
        """The verdict on ``ns``; ``new`` and ``rebased`` make it the time base."""
        if self.last is None or self._follows(ns, self.last):
            self.last, self._other = ns, None
            return NEW
        if ns == self.last:
            return DUPLICATE
        verdict = OLD if ns < self.last else AHEAD
        self.counts[verdict] += 1
        if self._other is not None and self._follows(ns, self._other[0]):
            self._other = (ns, self._other[1] + 1)
        elif self._other is None or ns != self._other[0]:
            self._other = (ns, 1)
        if self._other[1] >= self.rebase_after:
            self.last, self._other = ns, None
            self.counts["rebased"] += 1
            return REBASED
        return verdict
