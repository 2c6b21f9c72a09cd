"""The recorder keeps every message in realtime and says when it cannot.

Unit tests: the gap counters (plant states by ``seq`` per epoch; setpoints per chain tick, less
the ticks the chain passed over), the byte-bounded raw inbox, the states cut out of a trace's
own bytes, and the MCAP writer (byte for byte what mcap's ``Writer`` writes). The realtime test
runs the real system (``leadthrough up``, every service a process, the wall clock) and checks
the recording against the plant's and the chain's own numbering.
"""

from __future__ import annotations

import io
import json
import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from contracts import MESSAGES, PlantState, PlantTrace
from contracts.schemas_export import schema_text
from leadthrough.sandbox import isolated_deploy, start_up
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.recorder.gaps import SeqGaps, TickGaps
from services.recorder.mcap_file import RecordingWriter, read_messages
from services.recorder.node import state_texts
from services.runtime.inputs import RAW_ITEM_BYTES, RawInbox, RawInput

EPOCH = 1_700_000_000_000_000  # us: a run the recorder saw begin (drawn after SINCE)
SINCE = EPOCH - 5_000_000


# ---------------------------------------------------------------------- plant states
def _trace(counter: SeqGaps, epoch: int, first: int, n: int = 5) -> int:
    """Account one trace of ``n`` consecutive states from ``first``; return what it proved lost."""
    return sum(counter.add(epoch, s) for s in range(first, first + n))


def test_consecutive_traces_lose_nothing() -> None:
    g = SeqGaps(1, SINCE)
    for first in range(0, 1000, 5):
        assert _trace(g, EPOCH, first) == 0
    assert (g.lost, g.late, g.duplicates) == (0, 0, 0)
    assert g.newest is None


def test_a_missing_trace_is_counted_with_where_it_was() -> None:
    g = SeqGaps(1, SINCE)
    _trace(g, EPOCH, 0)
    _trace(g, EPOCH, 5)
    assert _trace(g, EPOCH, 15) == 5  # states 10..14 never came
    assert g.lost == 5
    assert g.newest is not None and (g.newest.epoch, g.newest.first, g.newest.count) == (EPOCH, 10, 5)
    _trace(g, EPOCH, 20)
    assert g.lost == 5


def test_the_first_trace_of_a_run_the_recorder_saw_begin_is_missed_if_it_never_came() -> None:
    g = SeqGaps(1, SINCE)
    assert _trace(g, EPOCH, 5) == 5  # states 0..4 lost: the run began after the recorder
    older = SeqGaps(1, SINCE)
    assert _trace(older, SINCE - 1, 5000) == 0  # a run already going when the recorder started
    assert older.lost == 0
    anyway = SeqGaps(1, None)
    assert _trace(anyway, EPOCH, 5000) == 0


def test_a_new_epoch_is_a_new_run_counted_from_its_own_start() -> None:
    """A plant restart: the old run's numbering ends, the new one starts at 0; an old-run
    state arriving after the restart is judged in its own run."""
    g = SeqGaps(1, SINCE)
    _trace(g, EPOCH, 0)
    _trace(g, EPOCH, 5)
    restarted = EPOCH + 30_000_000
    assert _trace(g, restarted, 0) == 0  # seq back to 0: no loss, no duplicate
    assert _trace(g, restarted, 5) == 0
    assert _trace(g, EPOCH, 10) == 0  # the old run's last trace, late
    assert _trace(g, restarted, 15) == 5  # a gap in the new run
    assert (g.lost, g.duplicates) == (5, 0)


def test_duplicates_and_late_states() -> None:
    g = SeqGaps(1, SINCE)
    _trace(g, EPOCH, 0, 10)
    assert g.add(EPOCH, 13) == 3  # 10, 11, 12 missing
    assert g.add(EPOCH, 11) == -1  # came late: not lost after all
    assert (g.lost, g.late) == (2, 1)
    assert g.add(EPOCH, 11) == 0 and g.duplicates == 1  # the same again
    assert g.add(EPOCH, 5) == 0 and g.duplicates == 2  # long seen
    assert g.add(EPOCH, 10) == -1 and g.add(EPOCH, 12) == -1  # the hole filled from both ends
    assert (g.lost, g.late, g.duplicates) == (0, 3, 2)
    assert g.add(EPOCH, 14) == 0


def test_a_hole_filled_in_its_middle_keeps_both_ends() -> None:
    g = SeqGaps(1, SINCE)
    g.add(EPOCH, 0)
    assert g.add(EPOCH, 10) == 9  # 1..9 missing
    assert g.add(EPOCH, 5) == -1
    assert g.add(EPOCH, 5) == 0  # now a duplicate
    assert g.add(EPOCH, 1) == -1 and g.add(EPOCH, 9) == -1
    assert g.lost == 6


def test_states_that_stop_coming_count_by_the_chains_numbering() -> None:
    """No later state shows the gap when the states stop coming (a link closed after a long
    stall): the chain's messages carry the seq of the state they answer and prove the rest."""
    g = SeqGaps(1, SINCE)
    _trace(g, EPOCH, 0, 1000)
    for tick in range(0, 3000, 5):  # the chain went on to tick 2995
        g.seen(EPOCH, tick)
    assert g.lost == 0 and g.tail() == 1996 and g.tail(slack=2000) == 0
    _trace(g, EPOCH, 1000, 2000)  # they came after all
    assert g.tail() == 0 and g.lost == 0
    g.seen(EPOCH + 1, 40)  # a run the recorder saw begin, of which no state came
    assert g.tail() == 41
    g.seen(SINCE - 1, 40)  # one older than the recorder: what came before it is unknown
    assert g.tail() == 41


def test_forged_epochs_cannot_grow_the_counter() -> None:
    g = SeqGaps(1, SINCE)
    for e in range(10_000):
        g.add(EPOCH + e, 0)
    assert len(g._streams) <= 8


# ---------------------------------------------------------------------- setpoints
def test_ticks_without_a_setpoint_are_lost_unless_the_chain_passed_over_them() -> None:
    every = 5
    t = TickGaps(every, resume=400, settle=3.0)
    for tick in range(0, 100, every):
        t.received("impedance", EPOCH, tick, now=0.0)
    t.received("impedance", EPOCH, 110, now=1.0)  # tick 100 and 105 missing
    assert t.missing == 2
    assert t.lost(now=1.5) == 0  # not settled: the LoopStats that explains it may come later
    t.passed_over(1)  # the impedance's LoopStats: it passed over one force sample
    assert t.lost(now=5.0) == 1 and t.final() == 1
    t.passed_over(1)  # the sensor's: it passed over one plant state
    assert t.lost(now=5.0) == 0 and t.final() == 0


def test_each_setpoint_source_is_numbered_on_its_own() -> None:
    """The impedance and a replay answer the same ticks; a replay played twice is no loss."""
    t = TickGaps(5, resume=400)
    for tick in range(0, 5000, 5):
        t.received("impedance", EPOCH, tick, now=0.0)
        if 100 <= tick < 200 or 4000 <= tick < 4100:  # two replays, 19 s apart
            t.received("replay", EPOCH, tick, now=0.0)
    assert t.missing == 0
    t.received("impedance", EPOCH, 5005, now=0.0)  # tick 5000 missing
    t.received("replay", EPOCH, 4105, now=0.0)  # tick 4100 missing
    assert t.missing == 2 and t.final() == 2
    t.received("impedance", EPOCH, 9005, now=0.0)  # the impedance answers every tick: 799 lost
    assert t.final() == 801


# ---------------------------------------------------------------------- the raw inbox
def test_raw_inbox_is_bounded_in_bytes_and_counts_what_it_drops() -> None:
    overflow: Counter[str] = Counter()
    inp = RawInput("plant/trace")
    box = RawInbox(overflow, limit=10 * (1000 + RAW_ITEM_BYTES))
    for _ in range(12):
        box.put(inp, "k", b"x" * 1000)
    assert len(box.items) == 10 and overflow == {"plant/trace": 2}
    got = box.take(4)
    assert len(got) == 4 and inp.received == 4 and len(box.items) == 6
    box.put(inp, "k", b"x" * 1000)  # room again
    assert len(box.items) == 7 and overflow["plant/trace"] == 2
    assert len(box.take(100)) == 7 and box.held == 0


# ---------------------------------------------------------------------- a trace's states
def _states(n: int) -> list[PlantState]:
    return [
        PlantState(
            epoch=EPOCH, seq=s, time=s * 1e-3, q=[0.1 * s, -0.2], qd=[1e-7, 2.5], force_raw=(0.5, -1.0), source="fmu"
        )
        for s in range(n)
    ]


@pytest.mark.parametrize("n", [1, 5, 100])
def test_states_are_cut_from_a_canonical_trace_as_their_own_encoding(n: int) -> None:
    states = _states(n)
    payload = PlantTrace(epoch=EPOCH, seq=n - 1, time=states[-1].time, states=states).model_dump_json().encode()
    trace = PlantTrace.model_validate_json(payload)
    texts = state_texts(payload, trace)
    assert texts == [s.model_dump_json().encode() for s in states]
    assert [PlantState.model_validate_json(t) for t in texts] == states


def test_a_trace_spelled_otherwise_is_never_cut_wrong() -> None:
    """Whatever the spelling of a valid trace, a text cut out of it is that state's own JSON
    (it validates to the very state the trace validated to); spellings whose cuts cannot be
    proven give None (each state is then encoded anew)."""
    states = _states(3)
    canonical = PlantTrace(epoch=EPOCH, seq=2, time=0.002, states=states).model_dump_json()
    head, _, body = canonical.partition('"states":')
    other = [_states(1)[0].model_dump_json()] * 3
    state = states[0].model_dump_json()
    spellings = {
        "whitespace between states": (canonical.replace("},{", "}, {"), None),
        "json's own spacing": (json.dumps(json.loads(canonical)), None),
        "states not last": ('{"states":' + body[:-1] + "," + head[1:-1] + "}", None),
        # a repeated key: validation takes the last, the first must not be what is cut
        "repeated states": (head + '"states":[' + ",".join(other) + "]," + '"states":' + body, None),
        "repeated, escaped": (head + '"states":[' + ",".join(other) + "]," + '"st\\u0061tes":' + body, None),
        "escaped key": (canonical.replace('"source"', '"sourc\\u0065"'), None),
        "a state's key repeated": (canonical.replace(state, state[:-1] + ',"q":[0.0,-0.2]}'), "cut"),
        "spaces inside a state": (canonical.replace('"q":[', '"q" : [ '), "cut"),
    }
    for what, (text, expect) in spellings.items():
        payload = text.encode()
        trace = PlantTrace.model_validate_json(payload)
        texts = state_texts(payload, trace)
        assert (texts is None) == (expect is None), what
        if texts is not None:
            assert [PlantState.model_validate_json(t) for t in texts] == list(trace.states), what


# ---------------------------------------------------------------------- the MCAP writer
def _messages() -> list[tuple[str, str, bytes, int, int]]:
    out = []
    for i in range(3000):
        topic = ("leadthrough/x/plant/state", "leadthrough/x/sensor/force", "leadthrough/x/other")[i % 3]
        kind = ("PlantState", "ForceSample", "NotAContract")[i % 3]
        t = i * 1_000_000 + (7919 * i) % 3_000_000  # not in order
        out.append((topic, kind, json.dumps({"seq": i, "pad": "x" * (i % 700)}).encode(), t, i))
    return out


@pytest.mark.parametrize("chunk_size", [4096, 256 * 1024])
def test_writer_writes_what_mcaps_writer_writes(tmp_path: Path, chunk_size: int) -> None:
    """Byte for byte the file mcap's own Writer makes of the same messages (no compression,
    chunk CRCs, message indexes, summary with its offsets and CRC), and mcap reads it back with
    every CRC checked."""
    msgs = _messages()
    mine = tmp_path / "mine.mcap"
    w = RecordingWriter(mine, chunk_size=chunk_size)
    for m in msgs:
        w.write(*m)
    w.finish()
    ref = io.BytesIO()
    mw = Writer(ref, chunk_size=chunk_size, compression=CompressionType.NONE)
    mw.start(profile="", library="leadthrough")
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    for topic, kind, payload, t, seq in msgs:
        if topic not in channels:
            if kind not in schemas:
                data = schema_text(kind).encode() if kind in MESSAGES else b""
                schemas[kind] = mw.register_schema(name=kind, encoding="jsonschema", data=data)
            channels[topic] = mw.register_channel(topic=topic, message_encoding="json", schema_id=schemas[kind])
        mw.add_message(channel_id=channels[topic], log_time=t, data=payload, publish_time=t, sequence=seq)
    mw.finish()
    assert mine.read_bytes() == ref.getvalue()
    with open(mine, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        got = [(c.topic, m.data, m.log_time, m.sequence) for _, c, m in reader.iter_messages(log_time_order=True)]
    assert sorted(got, key=lambda x: x[2]) == got and len(got) == len(msgs)
    assert w.counts == dict(Counter(m[0] for m in msgs))


# ---------------------------------------------------------------------- the real system
RUN_S = 12.0  # s of plant time


def _skipped(stats: list[dict[str, Any]], pattern: str) -> int:
    return sum(int(s["inputs"].get(pattern, {}).get("skipped", 0)) for s in stats)


def _check_realtime_recording(out: Path) -> None:
    deploy = isolated_deploy(DEFAULT_DEPLOY, out, mode="realtime")
    rates = load_deploy(deploy).deploy.rates
    every, n = rates.chain_every, round(RUN_S * rates.plant)
    mcap = out / "run.mcap"
    up = start_up(deploy, "--duration", str(RUN_S), "--scenario", "singularity", "--record", str(mcap))
    try:
        assert up.wait(RUN_S * 4 + 90) == 0, up.text[-3000:]
    finally:
        up.kill_all()
    states: dict[int, set[int]] = {}
    setpoints: set[int] = set()
    stats: dict[str, list[dict[str, Any]]] = {}
    for topic, m in read_messages(mcap):
        key = topic.split("/", 2)[-1]
        if key == "plant/state":
            states.setdefault(m["epoch"], set()).add(m["seq"])
        elif key == "setpoint":
            setpoints.add(m["seq"])
        elif key.startswith("stats/"):
            stats.setdefault(key[len("stats/") :], []).append(m)
    # every plant cycle's state, 0 to the last, in one run
    assert len(states) == 1, sorted(states)
    (seqs,) = states.values()
    assert seqs == set(range(n + 1)), f"{n + 1 - len(seqs)} of {n + 1} plant states missing"
    # every chain tick's setpoint, but the ticks the chain itself passed over (their LoopStats)
    passed = _skipped(stats.get("sensor", []), "plant/state/chain") + _skipped(
        stats.get("impedance", []), "sensor/force"
    )
    missing = sorted(set(range(0, n + 1, every)) - setpoints)
    assert len(missing) <= passed, f"ticks without a setpoint {missing[:20]}, passed over by the chain {passed}"
    # and the recorder says it lost nothing, in its LoopStats and in its closing line
    extra = stats["recorder"][-1]["extra"]
    assert extra.get("lost_states") == 0 and extra.get("lost_setpoints") == 0, extra
    line = next((ln for ln in up.lines if "[recorder] wrote" in ln), "")
    said = re.search(r"lost (\d+) plant states, (\d+) setpoints .*?(\d+) messages at its full inbox", line)
    assert said is not None, up.text[-3000:]
    assert (int(said.group(1)), int(said.group(3))) == (0, 0), line
    assert int(said.group(2)) == max(0, len(missing) - passed), line


@pytest.mark.slow
def test_realtime_recording_holds_every_state_and_setpoint(tmp_path: Path) -> None:
    """A short realtime run: the recording holds every plant cycle's state and every chain
    tick's setpoint, and the recorder's accounting says 0 lost."""
    failures = []
    for attempt in range(2):  # a realtime run on a shared machine is timing-sensitive: once more
        try:
            _check_realtime_recording(tmp_path / f"attempt{attempt}")
            return
        except AssertionError as exc:
            failures.append(str(exc))
            print(f"attempt {attempt + 1} failed: {exc}")
    raise AssertionError("both attempts failed:\n" + "\n".join(failures))
