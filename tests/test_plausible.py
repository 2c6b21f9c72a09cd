"""The run clock every node judges messages by: epochs, seq jumps, times ahead (pure, no Zenoh)."""

from __future__ import annotations

import pytest

from services.runtime.plausible import (
    EPOCH_AHEAD,
    FLOW_GAP,
    NEW_RUN_SEQS,
    OFFSET_DECAY,
    SILENT_AFTER,
    STEP_AFTER,
    STEP_COUNT,
    VOTE_WINDOW,
    VOTES_KEPT,
    Limits,
    RunClock,
)

RATE = 1000.0
LIM = Limits(rate=RATE, window=20, pace=2.0, lead=0.002, lead_ahead=0.010)
E1, E2 = 1_700_000_000_000_000, 1_700_000_000_500_000


def _running(realtime: bool = True, upto: int = 100) -> RunClock:
    """A clock that has followed run E1 to cycle ``upto`` in step with the wall clock."""
    c = RunClock(LIM, realtime)
    for k in range(upto + 1):
        assert c.judge(E1, k, k / RATE, False, wall=k / RATE) == "ok"
    return c


def test_first_message_sets_the_run_and_the_clock() -> None:
    c = RunClock(LIM, realtime=True)
    assert c.judge(E1, 5000, 5.0, False, wall=100.0) == "ok"  # a late joiner takes any seq
    assert (c.epoch, c.seq_max, c.t_max) == (E1, 5000, 5.0)
    assert c.now(100.5) == pytest.approx(5.5, abs=0.5 * OFFSET_DECAY)  # realtime: advanced by the wall clock
    assert RunClock(LIM, realtime=False).now(3.0) == 0.0


def test_other_epoch_is_dropped() -> None:
    c = _running()
    assert c.judge(E1 - 1, 101, 0.101, False, wall=0.101) == "other_epoch"  # an older run
    assert c.judge(E2, 5000, 5.0, False, wall=0.101) == "other_epoch"  # newer, but not at a run's start
    assert c.epoch == E1 and c.seq_max == 100


def test_a_newer_run_from_its_start_is_adopted_and_forgets_the_old_clock() -> None:
    c = _running(upto=900)
    assert c.judge(E2, 0, 0.0, False, wall=0.95) == "new_run"
    assert (c.epoch, c.seq_max, c.t_max, c.new_runs) == (E2, 0, 0.0, 1)
    assert c.judge(E1, 901, 0.901, False, wall=0.951) == "other_epoch"  # the old run is over
    assert c.judge(E2, 1, 0.001, False, wall=0.951) == "ok"
    assert c.judge(E2 + 1, NEW_RUN_SEQS + 1, 2.1, False, wall=1.0) == "other_epoch"


def test_the_plant_never_adopts_another_epoch() -> None:
    c = RunClock(LIM, realtime=True, own_epoch=E1)
    c.tick(10, 0.010, wall=0.010)
    assert c.judge(E2, 0, 0.0, False, wall=0.011) == "other_epoch"
    assert c.judge(0, 10, 0.010, False, wall=0.011) == "other_epoch"
    assert c.judge(E1, 10, 0.010, False, wall=0.011) == "ok"


def test_seq_jumps_beyond_the_window_and_the_wall_clock_are_dropped() -> None:
    c = _running()
    assert c.judge(E1, 10**12, 0.1, False, wall=0.1005) == "seq_jump"
    assert c.judge(E1, 100 + 21, 0.121, False, wall=0.1) == "seq_jump"  # no wall time passed: window only
    assert c.judge(E1, 100 + 20, 0.1015, False, wall=0.1) == "ok"
    assert c.seq_max == 120


def test_a_message_that_waited_in_the_inbox_is_not_a_seq_jump() -> None:
    """The plant ticks (seq 105 at wall 0.105 s) while a command of seq 100, which arrived at
    wall 0.060 s, still waits in its inbox: judged with its arrival time, it is behind the
    newest seq, not ahead (a negative wall-time allowance dropped it, and a lockstep plant
    then waited its whole lockstep_wait for a hand command that had come)."""
    for pace in (2.0, 20.0):
        c = RunClock(Limits(rate=RATE, window=20, pace=pace, lead=0.002, lead_ahead=0.010), False, own_epoch=E1)
        c.tick(105, 0.105, wall=0.105)
        assert c.judge(E1, 100, 0.105, True, wall=0.060) == "ok"
        assert c.judge(E1, 100 + 21 + 5, 0.126, False, wall=0.060) == "seq_jump"  # the window still holds


def test_a_stalled_consumer_accepts_what_the_plant_did_meanwhile() -> None:
    """SIGSTOP for 1 s: the plant went on 1000 cycles; that is plausible on the wall clock."""
    c = _running()
    assert c.judge(E1, 1100, 1.1, False, wall=1.1) == "ok"


def test_times_ahead_of_the_clock_are_dropped_but_leading_times_get_their_lead() -> None:
    c = _running()
    assert c.judge(E1, 100, 1e9, False, wall=0.1) == "time_ahead"
    assert c.judge(E1, 100, 0.103, False, wall=0.1) == "time_ahead"  # 3 ms ahead, 2 allowed
    assert c.judge(E1, 100, 0.1 + 0.005, True, wall=0.1) == "ok"  # a setpoint for one chain period on
    assert c.judge(E1, 100, 0.1 + 0.013, True, wall=0.1) == "time_ahead"
    assert c.t_max == pytest.approx(0.1)  # leading times do not move the clock


def test_lockstep_allows_a_faster_pace() -> None:
    c = RunClock(Limits(rate=RATE, window=20, pace=20.0, lead=0.002, lead_ahead=0.010), realtime=False)
    assert c.judge(E1, 0, 0.0, False, wall=0.0) == "ok"
    assert c.judge(E1, 1000, 1.0, False, wall=0.1) == "ok"  # 10 x real time
    assert c.judge(E1, 10_000, 10.0, False, wall=0.2) == "seq_jump"


def test_a_late_backlog_does_not_set_the_realtime_clock_back() -> None:
    """A node stopped for 1 s gets the messages of that second in a burst when it resumes: the
    clock keeps the least delayed offset it has seen (its credit decays only while measurements
    flow, FLOW_GAP of the silence at most), so the backlog is old by its clock, and each message
    moves the clock forward only."""
    c = RunClock(Limits(rate=RATE, window=250, pace=2.0, lead=0.25, lead_ahead=0.010), realtime=True)
    for k in range(101):  # plant time = wall time
        assert c.judge(E1, k, k / RATE, False, wall=k / RATE) == "ok"
    before = 1.1 - OFFSET_DECAY * FLOW_GAP  # the clock at wall 1.1 s, from the offset before the stop
    for k in range(101, 1101, 5):  # delivered at once, at wall 1.1 s
        assert c.judge(E1, k, k / RATE, False, wall=1.1) == "ok"
        assert c.now(1.1) == pytest.approx(max(before, k / RATE), abs=1e-9)
    assert c.now(1.1) - 0.101 >= 0.95  # the burst's first message is a second old by the clock


def test_the_realtime_clock_follows_a_plant_slower_than_the_wall_clock() -> None:
    """Overruns make the plant lose time against the wall clock: the offset memory forgets."""
    c = RunClock(LIM, realtime=True)
    for k in range(0, 20_000, 5):
        wall = k / RATE * 1.01  # the plant runs at 99 %
        assert c.judge(E1, k, k / RATE, False, wall=wall) == "ok"
    # (between messages the clock runs OFFSET_DECAY slower than the wall clock: 2.5 ms behind after 5 ms)
    assert c.now(20.0 * 1.01) == pytest.approx(20.0, abs=0.003)


@pytest.mark.parametrize("pace", [0.9, 0.7, 0.55])
def test_the_realtime_clock_follows_a_plant_losing_much_time_to_overruns(pace: float) -> None:
    """A loaded machine runs the simulated plant well below real time for seconds: a fresh
    message (delivered 1 ms after its time) must not look old (the impedance would pass it over
    as a backlog, BACKLOG_AGE 0.1 s), and the clock is never far ahead of the plant."""
    c = RunClock(LIM, realtime=True)
    worst = 0.0
    for k in range(0, 10_000, 5):  # 200 Hz of chain states
        t = k / RATE
        wall = t / pace + 0.001
        assert c.judge(E1, k, t, False, wall=wall) == "ok"
        worst = max(worst, c.now(wall + 0.004) - (t + 0.004 * pace))  # just before the next one
    assert worst <= 0.005, worst


@pytest.mark.parametrize("realtime", [True, False])
def test_a_clock_set_by_a_late_first_measurement_steps_to_a_consistent_stream(realtime: bool) -> None:
    """The first state came 0.3 s late (a gateway began with a stale board frame): every later
    one is "time ahead". After STEP_AFTER s and STEP_COUNT consistent ones, none accepted, the
    clock steps to them; before that, and for any one message, they are dropped."""
    lim = Limits(rate=RATE, window=250, pace=2.0 if realtime else 20.0, lead=0.25, lead_ahead=0.010)
    c = RunClock(lim, realtime)
    assert c.judge(E1, 0, 2.5, False, wall=0.0) == "ok"
    lag = 0.3 if realtime else 0.3 + 20.0 * 0.5  # lockstep: ahead of the clock's 20x pace too
    verdicts = []
    for k in range(1, 300):  # a 200 Hz stream, 0.3 s (lockstep: far) ahead of the clock
        w = k * 0.005
        verdicts.append(c.judge(E1, 5 * k, 2.5 + lag + w * (21.0 if not realtime else 1.0), False, wall=w))
        if verdicts[-1] != "time_ahead":
            break
    assert verdicts[-1] == "clock_step" and len(verdicts) - 1 >= STEP_COUNT
    assert (len(verdicts) - 1) * 0.005 >= STEP_AFTER - 0.005
    assert c.judge(E1, 5 * len(verdicts) + 5, c.t_max + 0.005, False, wall=len(verdicts) * 0.005 + 0.005) == "ok"


def test_a_forged_stream_cannot_step_the_clock_while_the_plant_gets_through() -> None:
    lim = Limits(rate=RATE, window=250, pace=2.0, lead=0.25, lead_ahead=0.010)
    c = RunClock(lim, True)
    for k in range(400):  # 2 s: the plant's states every 5 ms, a forged one 1 s ahead between them
        w = k * 0.005
        assert c.judge(E1, 5 * k, w, False, wall=w) == "ok"
        assert c.judge(E1, 5 * k + 1, w + 1.0, False, wall=w + 0.001) == "time_ahead"
    # and a lone far-future message is dropped however long the silence before it
    assert c.judge(E1, 2010, 9.0, False, wall=5.0) == "time_ahead"


# ---------------------------------------------------------------- epochs only from the plant
NOW_US = E2 + 10_000_000  # the wall clock [µs since 1970] the epochs are judged by: E1 and E2 are past


def _follower(quorum: frozenset[str] = frozenset()) -> RunClock:
    """A node that follows run E1 to cycle 100, its epoch taken from the plant's state."""
    c = RunClock(LIM, True, quorum=quorum, epoch_clock=lambda: NOW_US)
    for k in range(101):
        assert c.judge(E1, k, k / RATE, False, wall=k / RATE) == "ok"
    return c


def test_a_forged_epoch_on_another_key_is_never_adopted() -> None:
    """2^53 on sensor/force (issue 24): adopted, it locked the impedance out of the real stream."""
    c = _follower()
    assert c.judge(2**53, 0, 0.0, False, wall=0.101, source="sensor/force") == "foreign_epoch"
    assert c.judge(E1 - 1, 101, 0.101, False, wall=0.101, source="sensor/force") == "foreign_epoch"  # older
    assert c.judge(0, 101, 0.101, False, wall=0.101, source="setpoint") == "foreign_epoch"
    assert c.epoch == E1 and c.new_runs == 0
    assert c.judge(E1, 101, 0.101, False, wall=0.101, source="sensor/force") == "ok"  # the real stream goes on


def test_a_newer_epoch_on_another_key_waits_for_the_plant() -> None:
    c = _follower()
    assert c.judge(E2, 0, 0.0, True, wall=0.2, source="setpoint") == "pending"
    assert c.judge(E2, NEW_RUN_SEQS + 1, 2.0, True, wall=0.2, source="setpoint") == "foreign_epoch"
    assert c.epoch == E1  # still the old run: only the plant's state begins a new one
    assert c.judge(E2, 0, 0.0, False, wall=0.21) == "new_run"
    assert c.judge(E2, 0, 0.0, True, wall=0.2, source="setpoint") == "ok"  # the held one, judged again


def test_the_plant_s_epoch_must_be_plausible_by_the_wall_clock() -> None:
    """A forged PlantState epoch far in the future (a state key put by another path, a plant
    with a broken clock) is not adopted; one within EPOCH_AHEAD of the wall clock is."""
    c = _follower()
    assert c.judge(2**53, 0, 0.0, False, wall=0.2) == "other_epoch"
    assert c.judge(NOW_US + EPOCH_AHEAD + 1, 0, 0.0, False, wall=0.2) == "other_epoch"
    assert c.judge(NOW_US + EPOCH_AHEAD, 0, 0.0, False, wall=0.2) == "new_run"
    fresh = RunClock(LIM, True, epoch_clock=lambda: NOW_US)  # a node that follows no run yet
    assert fresh.judge(2**53, 5000, 5.0, False, wall=1.0) == "other_epoch"
    assert fresh.judge(E1, 5000, 5.0, False, wall=1.0) == "ok" and fresh.epoch == E1


Q = frozenset({"sensor/force", "supervisor/damping"})  # the impedance's judged inputs
FORCE, DAMPING = "sensor/force", "supervisor/damping"


def _impedance(upto: int = 100) -> RunClock:
    """A node that takes no plant state (the impedance): it has followed run E1 to cycle
    ``upto`` (walls 0 .. upto / RATE), on the force and the damping, both live."""
    c = RunClock(LIM, True, quorum=Q, epoch_clock=lambda: NOW_US)
    assert c.judge(E1, 0, 0.0, False, wall=0.0, source=FORCE) == "pending"  # the damping may be starting
    for k in range(upto + 1):
        assert c.judge(E1, k, k / RATE, False, wall=k / RATE + 1e-4, source=DAMPING) == "ok"
        assert c.judge(E1, k, k / RATE, False, wall=k / RATE + 2e-4, source=FORCE) == "ok"
    return c


def test_a_node_without_the_plant_s_state_needs_its_live_quorum() -> None:
    """The impedance takes no PlantState: it follows a new run only when the force (the
    sensor's key) and the damping (the supervisor's), while both are heard, say it within
    VOTE_WINDOW, so one stolen certificate cannot move it."""
    c = _impedance()
    for k in range(500):  # a forged, plausible epoch on the force key alone, for 2.5 s ...
        w = 0.105 + 0.005 * k
        assert c.judge(E2, k, k * 0.005, False, wall=w, source=FORCE) == "pending"
        # ... while the supervisor is live on the real run
        assert c.judge(E1, 105 + 5 * k, w, False, wall=w + 1e-4, source=DAMPING) == "ok"
    assert (c.epoch, c.new_runs) == (E1, 0)
    # the plant restarted (0.3 s later): sensor and supervisor both take E2 + 1 from its state
    assert c.judge(E2 + 1, 0, 0.0, False, wall=2.9, source=DAMPING) == "pending"
    assert c.judge(E2 + 1, 0, 0.0, False, wall=2.9001, source=FORCE) == "new_run"
    assert (c.epoch, c.new_runs) == (E2 + 1, 1)
    # a vote older than VOTE_WINDOW counts no more
    c2 = _impedance()
    assert c2.judge(E2, 0, 0.0, False, wall=1.0, source=DAMPING) == "pending"
    assert c2.judge(E1, 1500, 1.5, False, wall=1.5, source=DAMPING) == "ok"  # (both keys still heard)
    assert c2.judge(E1, 1500, 1.5, False, wall=1.5, source=FORCE) == "ok"
    assert c2.judge(E2, 5, 0.005, False, wall=1.0 + VOTE_WINDOW + 0.01, source=FORCE) == "pending"
    assert c2.judge(E2, 10, 0.01, False, wall=1.0 + VOTE_WINDOW + 0.02, source=DAMPING) == "new_run"
    # the first run of a node that follows none yet needs the quorum as well
    c3 = RunClock(LIM, False, quorum=Q, epoch_clock=lambda: NOW_US)
    assert c3.judge(E1, 0, 0.0, False, wall=0.0, source=FORCE) == "pending"
    assert c3.judge(E1, 0, 0.0, False, wall=0.001, source=DAMPING) == "ok" and c3.epoch == E1
    assert c3.judge(E1, 0, 0.0, False, wall=0.002, source=FORCE) == "ok"


def test_a_silent_quorum_key_has_no_vote() -> None:
    """The supervisor down or restarting when the plant restarts: the impedance follows the
    new run on the force alone once the damping has been silent for SILENT_AFTER (it runs on
    its fallback damping), and the supervisor's late damping, long after the run's start, is
    of that run. Never an implausible epoch, though, nor one the sensor says late and alone."""
    c = _impedance()  # the damping last heard at 0.1
    t0 = 0.3  # the plant restarted with E2; the sensor follows at once
    k = 0
    while t0 + 0.005 * k - 0.1 <= SILENT_AFTER:
        w = t0 + 0.005 * k
        assert c.judge(2**53, 5 * k, 0.005 * k, False, wall=w, source=FORCE) == "foreign_epoch"
        assert c.judge(NOW_US + EPOCH_AHEAD + 1, 5 * k, 0.005 * k, False, wall=w, source=FORCE) == "foreign_epoch"
        assert c.judge(E2, 5 * k, 0.005 * k, False, wall=w, source=FORCE) == "pending"
        k += 1
    w = t0 + 0.005 * k
    assert c.judge(NOW_US + EPOCH_AHEAD + 1, 5 * k, 0.005 * k, False, wall=w, source=FORCE) == "foreign_epoch"
    assert c.judge(E2, 5 * k, 0.005 * k, False, wall=w, source=FORCE) == "new_run"
    assert (c.epoch, c.new_runs) == (E2, 1) and 5 * k <= NEW_RUN_SEQS
    # the supervisor back 3 s later: its first damping (cycle 3000 of E2) is of the run followed
    assert c.judge(E2, 3000, 3.0, False, wall=t0 + 3.0, source=DAMPING) == "ok"
    assert c.judge(E2, 3000, 3.0, False, wall=t0 + 3.0001, source=FORCE) == "ok"
    # a fresh impedance with no supervisor running at all takes the sensor's run after a second
    fresh = RunClock(LIM, True, quorum=Q, epoch_clock=lambda: NOW_US)
    assert fresh.judge(E1, 9000, 9.0, False, wall=50.0, source=FORCE) == "pending"
    assert fresh.judge(E1, 9500, 9.5, False, wall=50.0 + SILENT_AFTER / 2, source=FORCE) == "pending"
    assert fresh.judge(E1, 10001, 10.001, False, wall=51.001, source=FORCE) == "ok" and fresh.epoch == E1


def test_a_candidate_s_later_messages_still_vote() -> None:
    """A plant that ran past NEW_RUN_SEQS while a silent supervisor still had its vote (a
    lockstep plant runs faster than the wall clock): the sensor's later messages of the run it
    said at the start still vote, so the impedance is not left in the dead run. A new epoch
    first said late is no candidate: still foreign."""
    c = _impedance()
    for k in range(3001):  # the new run's first 3000 cycles in 0.3 s of wall time
        verdict = c.judge(E2, k, k / RATE, False, wall=0.2 + k * 1e-4, source=FORCE)
        assert verdict == "pending", k
    assert c.judge(E2 + 7, 5000, 5.0, False, wall=1.2, source=FORCE) == "foreign_epoch"
    assert c.epoch == E1
    assert c.judge(E2, 5000, 5.0, False, wall=1.2, source=FORCE) == "new_run" and c.epoch == E2


def test_a_flood_of_forged_epochs_keeps_few_votes() -> None:
    q = frozenset({"sensor/force", "supervisor/damping"})
    c = _follower(q)
    for k in range(1000):
        assert c.judge(E2 + k, 0, 0.0, False, wall=0.2, source="sensor/force") == "pending"
    assert len(c._votes) <= VOTES_KEPT


def test_the_plant_drops_another_epoch_on_its_inputs_as_foreign() -> None:
    c = RunClock(LIM, realtime=True, own_epoch=E1, epoch_clock=lambda: NOW_US)
    c.tick(10, 0.010, wall=0.010)
    assert c.judge(E2, 0, 0.0, False, wall=0.011, source="position/command") == "foreign_epoch"
    assert c.judge(E1, 10, 0.010, False, wall=0.011, source="position/command") == "ok"
