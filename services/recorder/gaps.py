"""The recorder's loss accounting: which messages of a numbered stream never reached it.

Plant states (:class:`SeqGaps`): the plant numbers them with consecutive ``seq`` per run
(epoch), inside a PlantTrace and across traces, and never skips one, so a state arriving with
a higher number than the next one expected proves the ones in between lost. A message that
fills such a hole later (out of order) takes its loss back; one seen before (or too old to
tell) is a duplicate. A new epoch is a new run: counting begins at seq 0 if the recorder was
already running when the plant drew that epoch (``since``: an epoch is the plant's start time
in microseconds), else at the first state seen of it (a recorder started, or restarted, into a
running run cannot know what came before it). States that stop coming leave no gap behind
them (a link that closed after a long stall): the hand chain's messages carry the seq of the
state they answer, so they prove how far the plant has run (:meth:`SeqGaps.seen`), and the
states missing beyond the newest that came count too (:meth:`SeqGaps.tail`).

Setpoints (:class:`TickGaps`): each source (the impedance, a replay) answers every chain tick
with a setpoint numbered by the tick's ``seq``, so the ticks missing from the numbering are
counted the same way (a replay silent for more than ``resume`` ticks stopped and started again,
played twice, and lost nothing). But in realtime the chain passes over a tick now and
then (the sensor and the impedance take only their input's newest message: their LoopStats
``skipped``), and such a tick never had a setpoint: the ticks the chain says it passed over are
not lost. Measured: of 4 ticks missing in a 120 s realtime run, 4 were passed over (2 by the
sensor, 2 by the impedance); the LoopStats come up to seconds apart from the setpoints (other
routes), so a missing tick is counted once ``settle`` s old, and at the end all of them.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field

#: Epochs followed at once: a plant restarting over and over (or forged epochs) cannot grow this.
EPOCHS_KEPT = 8
#: Holes (ranges of missing numbers) remembered per epoch, for late arrivals to fill.
HOLES_KEPT = 256


@dataclass
class _Stream:
    """One epoch of one stream: the next step index expected and the holes still open."""

    next: int
    holes: list[list[int]] = field(default_factory=list)  # [first, end) step indexes, ascending


@dataclass
class Gap:
    """The newest gap: ``count`` messages missing from ``first`` on (a seq), in ``epoch``."""

    epoch: int
    first: int
    count: int


class SeqGaps:
    """Counts the messages missing from streams numbered ``0, step, 2*step, ...`` per epoch.

    ``step``: seq increment between two messages (1: plant states; ``every``: setpoints);
    ``since``: the recorder's start [us since 1970] (None: always count from the first seen);
    ``resume``: a gap of more steps than this is a restart of the source, not a loss (None: every
    gap is a loss). Totals (``lost``, ``late``, ``duplicates``) are since the counter was made.
    """

    def __init__(self, step: int = 1, since: int | None = None, resume: int | None = None) -> None:
        if step < 1:
            raise ValueError(f"step {step} < 1")
        self.step = step
        self.since = since
        self.resume = resume
        self.lost = 0  # messages missing, less those that came late
        self.late = 0  # messages that came after a newer one (a hole filled)
        self.duplicates = 0  # messages seen before (or older than any hole remembered)
        self.newest: Gap | None = None
        self._streams: OrderedDict[int, _Stream] = OrderedDict()
        self._seen: OrderedDict[int, int] = OrderedDict()  # epoch -> highest seq known to exist

    def seen(self, epoch: int, seq: int) -> None:
        """Another message proves that message ``seq`` of run ``epoch`` exists (the chain's
        messages carry the seq of the plant state they answer), whether or not it came."""
        if seq > self._seen.get(epoch, -1):
            self._seen[epoch] = seq
            while len(self._seen) > EPOCHS_KEPT:
                self._seen.popitem(last=False)

    def tail(self, slack: int = 0) -> int:
        """Messages known to exist (:meth:`seen`) beyond the newest that came, less ``slack``
        (the ones still on their way): what stops coming counts, though no later one shows
        a gap. A run older than ``since`` with nothing come of it counts nothing."""
        out = 0
        for epoch, seq in self._seen.items():
            st = self._streams.get(epoch)
            if st is not None:
                newest = st.next - 1
            elif self.since is not None and epoch > self.since:
                newest = -1
            else:
                continue
            out += max(0, seq // self.step - newest - slack)
        return out

    def add(self, epoch: int, seq: int) -> int:
        """Account message ``seq`` of run ``epoch``; return how many it proved lost (-1: it
        filled a hole)."""
        k = seq // self.step
        st = self._streams.get(epoch)
        if st is None:
            first = 0 if self.since is not None and epoch > self.since else k
            st = self._streams[epoch] = _Stream(first)
            while len(self._streams) > EPOCHS_KEPT:
                self._streams.popitem(last=False)
        if k == st.next:  # the usual case: the next one
            st.next = k + 1
            return 0
        if k > st.next:
            missing = k - st.next
            if self.resume is not None and missing > self.resume:
                st.next = k + 1
                return 0
            st.holes.append([st.next, k])
            if len(st.holes) > HOLES_KEPT:
                del st.holes[0]
            self.lost += missing
            self.newest = Gap(epoch, st.next * self.step, missing)
            st.next = k + 1
            return missing
        for i in range(len(st.holes) - 1, -1, -1):  # older than expected: a hole filled late?
            lo, hi = st.holes[i]
            if lo <= k < hi:
                if hi - lo == 1:
                    del st.holes[i]
                elif k == lo:
                    st.holes[i][0] = k + 1
                elif k == hi - 1:
                    st.holes[i][1] = k
                else:
                    st.holes[i : i + 1] = [[lo, k], [k + 1, hi]]
                self.lost -= 1
                self.late += 1
                return -1
            if hi <= k:
                break
        self.duplicates += 1
        return 0


class TickGaps:
    """Chain ticks without a setpoint in the recording, less those the chain passed over.

    ``step``: the chain's ``every`` (plant cycles per tick); ``resume``: see :class:`SeqGaps`,
    for the sources in ``resumable`` only (a replay plays and stops; the impedance answers
    every tick of a run); ``settle``: s of wall time a missing tick waits for the LoopStats that
    may explain it. Call :meth:`received` for each setpoint (per source: the impedance, a
    replay), :meth:`passed_over` with each ``skipped`` the chain's LoopStats report on its tick inputs.
    """

    def __init__(
        self, step: int, resume: int | None = None, settle: float = 3.0, resumable: tuple[str, ...] = ("replay",)
    ) -> None:
        self.step = step
        self.resume = resume
        self.resumable = resumable
        self.settle = settle
        self.skipped = 0  # ticks the chain said it passed over
        self._sources: dict[str, SeqGaps] = {}
        self._pending: deque[tuple[float, int]] = deque()  # (wall time [s], ticks found missing then)
        self._settled = 0  # ticks missing, found more than ``settle`` s ago

    @property
    def missing(self) -> int:
        """Ticks without a setpoint so far (all sources)."""
        return sum(g.lost for g in self._sources.values())

    def received(self, source: str, epoch: int, seq: int, now: float) -> None:
        """A setpoint of ``source`` (run ``epoch``, tick ``seq``) reached the recorder at wall time ``now`` [s]."""
        gaps = self._sources.get(source)
        if gaps is None:
            resume = self.resume if source in self.resumable else None
            gaps = self._sources[source] = SeqGaps(self.step, None, resume)
        n = gaps.add(epoch, seq)
        if n:
            self._pending.append((now, n))

    def passed_over(self, n: int) -> None:
        """The chain's LoopStats said it passed over ``n`` more ticks (no setpoint for them)."""
        self.skipped += max(0, n)

    def lost(self, now: float) -> int:
        """Setpoints lost on the way, as far as settled by wall time ``now`` [s]."""
        while self._pending and now - self._pending[0][0] >= self.settle:
            self._settled += self._pending.popleft()[1]
        return max(0, self._settled - self.skipped)

    def final(self) -> int:
        """Setpoints lost on the way, every missing tick counted (at the end of the run)."""
        return max(0, self.missing - self.skipped)
