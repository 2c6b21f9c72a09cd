"""What a node believes about the run it is in: the run's epoch and how far its clock has come.

Pure (no Zenoh): :class:`RunClock` decides, for each decoded message, whether it is plausible
and so may reach a core. A message's own ``seq`` and ``time`` are a sender's claim; they are
trusted only as far as they fit what this node has seen and its own wall clock:

* **epoch** — every message carries the epoch of the run it belongs to (the plant draws a new
  one each time it starts: microseconds since 1970). Only the plant's own state (``source``
  :data:`PLANT`: a message on the plant's state keys, which only the plant's certificate may
  put) brings a new epoch: a *newer* one at the start of its run (``seq`` within
  :data:`NEW_RUN_SEQS` cycles; any seq for a node that follows no run yet), and no more than
  :data:`EPOCH_AHEAD` [µs] ahead of this node's wall clock (2^53 is the year 2255): the plant
  restarted, so the node adopts the new epoch, forgets the old run's inputs and
  resynchronises. A message on any other key of an epoch not the adopted one is never
  adopted: it is ``foreign_epoch`` (dropped and counted), or, if its epoch could be the
  plant's next one (newer, plausible, at a run's start), ``pending``: the node holds it until
  the plant's state brings that epoch (then it is used) or drops it as ``foreign_epoch``.
  A node that takes no plant state (the impedance) follows the services that do: a new epoch
  is adopted only when every *live* key of its ``quorum`` (the inputs it judges, each put by
  another service's certificate) has said it within :data:`VOTE_WINDOW` [s], so one forged key
  (one stolen certificate) cannot move it to another run while the others are heard on theirs.
  A key silent for :data:`SILENT_AFTER` [s] (its service down or restarting; never heard once
  this node has listened that long) has no vote: it does not hold the node in a dead run (the
  impedance then runs on its fallback damping). Once an epoch has a vote (said at its run's
  start), a quorum key's later messages of it vote too, whatever their seq: a service that
  comes back late still brings it (a forger picks its seq anyway, so this opens nothing).
* **seq** — a message may be at most ``window`` cycles ahead of the newest seq seen, plus what
  the plant can have advanced since on this node's wall clock (``rate`` x elapsed x ``pace``).
* **time** — a message may be at most ``lead`` [s] ahead of this node's clock (the newest time
  seen, advanced by the wall clock in realtime); setpoints and hand commands say a time one
  chain period ahead by design (``leads``), so they get ``lead_ahead`` more.

The first plausible message of a run sets the clock; later ones move it forward only. If
every measurement is "time ahead" for :data:`STEP_AFTER` seconds (:data:`STEP_COUNT` or more,
consistent with each other, none accepted), the first one came late: the clock steps to them
(``clock_step``, which the node reports) rather than drop the plant's states for good. In
realtime the clock is the wall clock plus the largest offset (plant time minus arrival time)
seen over the last :data:`OFFSET_MEMORY` seconds: the least delayed message tells best where
the plant is. Each offset loses :data:`OFFSET_DECAY` of credit per second of *flow*: wall time
while measurements keep arriving, gaps between arrivals counting at most :data:`FLOW_GAP`. So a
plant that runs slower than the wall clock (measurements keep coming, each a little later than
the last one promised) is followed, while after a stall of this node (nothing arrived, then the
backlog at once) the remembered offset still has its credit and the backlog is old by the clock.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

#: A newer epoch is adopted only from a message this close to the start of its run [cycles]
#: (a restarted plant begins at seq 0; two seconds at 1 kHz leaves room for start-up).
NEW_RUN_SEQS = 2000

#: Wall time [s] over which a realtime node remembers how far ahead of its wall clock the plant
#: has been: longer than the stalls it must see through (a process stopped for a second).
OFFSET_MEMORY = 2.0
#: How fast [s per s of flow] a remembered offset loses credit. It must exceed the time a
#: realtime plant loses to overruns (it resynchronises its schedule instead of bursting): a
#: loaded machine (CPU steal, 2 cores) runs the simulated plant at 70-90 % of real time for
#: seconds, and a clock that stayed ahead of it made every fresh force sample look like a
#: stall's backlog (the impedance passed them all over and the arm braked). At 0.5 a plant at
#: half speed or more is followed within a message.
OFFSET_DECAY = 0.5
#: Longest gap [s] between two measurements' arrivals that counts as flow (decays credit): ten
#: chain periods. A longer silence is a stall, of this node or of the plant, not a slow plant.
FLOW_GAP = 0.05

#: Wall time [s] and count of measurements that must all be "time ahead", mutually consistent
#: and with none accepted in between, before the clock steps to them. A node whose first
#: measurement came late (a gateway that began its run with a stale board frame) would else drop
#: every fresh one for the whole run. A forged stream cannot step it while the plant's own
#: measurements get through: one accepted measurement starts the count again.
STEP_AFTER = 1.0
STEP_COUNT = 20

#: How far [µs] a new epoch may be ahead of this node's wall clock (``time.time``): the plant
#: draws its epoch from its own wall clock, so one further ahead is forged (or the hosts' clocks
#: disagree by more than a second, which the deployment must not allow).
EPOCH_AHEAD = 1_000_000
#: Wall time [s] within which every live key of a quorum must say a new epoch for it to be adopted.
VOTE_WINDOW = 1.0
#: Wall time [s] a quorum key may be silent (no message of any epoch) and still have a vote: its
#: service sends at the chain rate while the plant runs, so a second of silence is one down or
#: restarting, which must not hold the node in a dead run.
SILENT_AFTER = 1.0
#: Epochs a quorum node keeps votes for at most (a flood of forged epochs is bounded).
VOTES_KEPT = 8
#: The ``source`` of a message on the plant's state keys: the one that brings a new epoch.
PLANT = "plant"

Verdict = Literal["ok", "new_run", "other_epoch", "foreign_epoch", "pending", "seq_jump", "time_ahead", "clock_step"]


@dataclass(slots=True)
class _Ahead:
    """A run of "time ahead" measurements: since ``wall`` [s], ``count`` of them; the newest of
    seq ``seq``, time ``t`` [s] and ``offset`` (time minus arrival [s]; realtime)."""

    wall: float
    offset: float
    seq: int
    t: float
    count: int


@dataclass(frozen=True, slots=True)
class Limits:
    """How far a message may run ahead of what a node has seen.

    ``rate``: plant cycles per second [Hz]; ``window``: seqs ahead always allowed [cycles];
    ``pace``: how many times faster than the wall clock the plant may run (lockstep runs
    faster than real time); ``lead``: seconds a message's time may be ahead of the clock [s];
    ``lead_ahead``: more seconds for messages whose time is ahead by design [s].
    """

    rate: float
    window: int
    pace: float
    lead: float
    lead_ahead: float


def wall_us() -> int:
    """This host's wall clock [µs since 1970]: what an epoch is compared with."""
    return time.time_ns() // 1000


class RunClock:
    """The epoch a node follows and the newest ``seq`` and ``time`` it has seen of it.

    ``own_epoch``: the node *is* the clock (the plant): it never adopts another epoch.
    ``quorum``: the keys that must all say a new epoch before it is adopted (those silent for
    :data:`SILENT_AFTER` excepted), for a node that takes no plant state (empty: only the
    plant's state brings one). ``epoch_clock``: the wall clock [µs since 1970] epochs are
    judged by (injected in tests).
    """

    def __init__(
        self,
        limits: Limits,
        realtime: bool,
        own_epoch: int = 0,
        quorum: frozenset[str] = frozenset(),
        epoch_clock: Callable[[], int] = wall_us,
    ) -> None:
        self.limits = limits
        self.realtime = realtime
        self.epoch = own_epoch
        self.authoritative = own_epoch != 0
        self.quorum = quorum
        self.epoch_clock = epoch_clock
        self.new_runs = 0  # epochs adopted after the first
        self._votes: dict[int, dict[str, float]] = {}  # candidate epoch -> quorum key -> wall time [s] it said it
        self._heard: dict[str, float] = {}  # quorum key -> wall time [s] of its newest message, any epoch
        self._since: float | None = None  # wall time [s] of the first message judged: listening since
        self._forget()

    def _forget(self) -> None:
        self.seq_max = -1  # newest seq seen in this epoch (-1: none yet)
        self.t_max = 0.0  # newest time seen in this epoch [s] (valid once timed)
        self.timed = False
        self._wall_seq = 0.0  # wall time [s] the newest seq was seen
        self._wall_t = 0.0  # wall time [s] the newest time was seen
        # realtime: (arrival wall time, offset + OFFSET_DECAY * flow at arrival) [s], keys decreasing
        self._offsets: deque[tuple[float, float]] = deque()
        self._flow = 0.0  # flow [s] at the newest measurement's arrival (see FLOW_GAP)
        self._arrived: float | None = None  # wall time [s] of the newest measurement's arrival
        self._ahead: _Ahead | None = None  # measurements dropped as "time ahead" since the last accepted
        self.stepped = 0.0  # how far [s] the clock stepped last (``clock_step``)

    def tick(self, seq: int, t: float, wall: float) -> None:
        """The clock itself (the plant) says where it is: cycle ``seq`` at time ``t`` [s]."""
        self.seq_max, self._wall_seq = seq, wall
        self._measured(t, wall)

    def now(self, wall: float) -> float:
        """This node's estimate of the plant time [s] at wall time ``wall`` [s]: in realtime the
        wall clock plus the largest recent offset, in lockstep the newest time seen."""
        if not (self.realtime and self._offsets):
            return self.t_max
        while len(self._offsets) > 1 and self._offsets[0][0] < wall - OFFSET_MEMORY:
            self._offsets.popleft()
        return max(self.t_max, wall + self._offsets[0][1] - OFFSET_DECAY * self._flow_at(wall))

    def _flow_at(self, wall: float) -> float:
        """The flow [s] at wall time ``wall`` [s]: since the newest arrival, at most FLOW_GAP more."""
        if self._arrived is None:
            return 0.0
        return self._flow + min(max(0.0, wall - self._arrived), FLOW_GAP)

    def _measured(self, t: float, wall: float) -> None:
        """A measurement of plant time ``t`` [s] arrived at wall time ``wall`` [s]."""
        if t > self.t_max or not self.timed:
            self.t_max, self._wall_t, self.timed = t, wall, True
        if self.realtime:
            if self._arrived is None or wall >= self._arrived:
                self._flow, self._arrived = self._flow_at(wall), wall
            key = t - wall + OFFSET_DECAY * self._flow  # the offset, decayed alike for all at any later time
            while self._offsets and self._offsets[-1][1] <= key:
                self._offsets.pop()
            self._offsets.append((wall, key))

    def _steps_to(self, seq: int, t: float, wall: float) -> bool:
        """Count a measurement (``seq``, time ``t`` [s], arrived at ``wall`` [s]) dropped as
        "time ahead"; True once such measurements, consistent with each other (seq and time
        increasing; realtime: each one's offset within ``lead`` of the one before), have come
        for ``STEP_AFTER`` s of wall time and ``STEP_COUNT`` messages, none accepted between."""
        a, off = self._ahead, t - wall
        if a is None or seq <= a.seq or t < a.t or (self.realtime and abs(off - a.offset) > self.limits.lead):
            self._ahead = _Ahead(wall, off, seq, t, 1)
            return False
        a.seq, a.t, a.offset, a.count = seq, t, off, a.count + 1  # (a slow plant's offset drifts)
        if wall - a.wall >= STEP_AFTER and a.count >= STEP_COUNT:
            self._ahead = None
            return True
        return False

    def could_begin(self, epoch: int, seq: int) -> bool:
        """Could ``epoch`` be the plant's next run, from a message of cycle ``seq``: newer than
        the one followed, at its run's start (any seq while none is followed), and not ahead
        of this node's wall clock by more than :data:`EPOCH_AHEAD` (range checked first)."""
        if self.authoritative or not (0 < epoch <= self.epoch_clock() + EPOCH_AHEAD):
            return False
        return self.epoch == 0 or (epoch > self.epoch and 0 <= seq <= NEW_RUN_SEQS)

    def live(self, key: str, wall: float) -> bool:
        """Whether quorum key ``key`` has a vote at wall time ``wall`` [s]: a message of any
        epoch came on it within :data:`SILENT_AFTER`, or it was never heard and this node has
        listened for less than that (its service may be starting)."""
        heard = self._heard.get(key, wall if self._since is None else self._since)
        return wall - heard <= SILENT_AFTER

    def _epoch(self, epoch: int, seq: int, wall: float, source: str) -> Verdict:
        """The verdict on a message of an epoch not the one followed, from ``source``: adopt
        it (``ok`` for the first run, ``new_run``), hold it (``pending``) or drop it."""
        voter = source != PLANT and source in self.quorum
        # a candidate's later messages vote whatever their seq (a late service still brings it)
        late = voter and epoch in self._votes and self.could_begin(epoch, 0)
        if not (late or self.could_begin(epoch, seq)):
            return "other_epoch" if source == PLANT else "foreign_epoch"
        if source != PLANT:
            if not voter:
                return "pending"  # until the plant's state says it
            said = self._votes.setdefault(epoch, {})
            said[source] = wall
            while len(self._votes) > VOTES_KEPT:  # the oldest-said candidate goes first
                del self._votes[min(self._votes, key=lambda e: max(self._votes[e].values()))]
            # every live key must have said it (a silent one, down or restarting, has no vote)
            if not all(wall - said.get(k, -math.inf) <= VOTE_WINDOW for k in self.quorum if self.live(k, wall)):
                return "pending"
        self._votes.clear()
        verdict: Verdict = "ok"
        if self.epoch != 0:
            verdict = "new_run"
            self.new_runs += 1
        self.epoch = epoch
        self._forget()
        return verdict

    def judge(self, epoch: int, seq: int, t: float, leads: bool, wall: float, source: str = PLANT) -> Verdict:
        """Whether a message (``epoch``, cycle ``seq``, time ``t`` [s]) arriving at wall time
        ``wall`` [s] on ``source`` (:data:`PLANT`: the plant's state; else its topic key) may be
        used; ``"new_run"``: yes, and it begins a new run (resynchronise); ``"pending"``: not
        yet, it may be of the plant's next run (hold it, judge it again once that is adopted).
        ``leads``: its time is ahead of its measurement by design (up to ``lead_ahead``)."""
        lim = self.limits
        verdict: Verdict = "ok"
        if self._since is None:
            self._since = wall
        if source in self.quorum and wall > self._heard.get(source, -math.inf):
            self._heard[source] = wall  # heard, whatever its epoch: the key's service is live
        if epoch != self.epoch:
            verdict = self._epoch(epoch, seq, wall, source)
            if verdict not in ("ok", "new_run"):
                return verdict
        ahead = lim.lead_ahead if leads else 0.0
        # (a message that waited in the inbox arrived before the newest seq was seen, e.g. the
        # plant's own tick: no wall time passed for it, never a negative allowance)
        elapsed = max(0.0, wall - self._wall_seq)
        if self.seq_max >= 0 and seq > self.seq_max + lim.window + lim.rate * lim.pace * elapsed:
            return "seq_jump"
        if self.timed:
            since = max(0.0, wall - self._wall_t)
            # realtime: the clock without the credit lost since the newest measurement (what the
            # decay takes off; a silence counts FLOW_GAP at most, as in now())
            if self.realtime:
                clock = self.now(wall) + OFFSET_DECAY * min(since, FLOW_GAP)
            else:
                clock = self.t_max + lim.pace * since
            if t - ahead > clock + lim.lead:
                if leads or not self._steps_to(seq, t, wall):
                    return "time_ahead"
                self.stepped, verdict = t - clock, "clock_step"
            elif not leads:
                self._ahead = None
        if seq > self.seq_max:
            self.seq_max, self._wall_seq = seq, wall
        if not leads:  # only measurements move the clock
            self._measured(t, wall)
        elif not self.timed:  # the first time of the run: a leading one counts as its measurement's
            self._measured(t - ahead, wall)
        return verdict
