"""Operator core: the simulated operator's hand anchor (pure: no I/O, no clock).

The operator grips the handle after ``start_delay`` [s] (once the force sensor has tared), then
works through a list of *moves*. Each move is a path for the hand anchor, a straight line to a
Cartesian target or, for a joint-space target, the arc the tool point would sweep if the joints
moved there together. The anchor follows the path with a trapezoidal speed profile
(``hand_speed`` [m/s], ``hand_accel`` [m/s^2]) and pulls the arm through the hand spring-damper
simulated in the plant, so what the operator *feels* is the contact force on the hand and how
fast the arm keeps up.

Behaviours (``behaviour`` in the scenario):

* ``scripted``: plays the moves and nothing else (the plain guiding run).
* ``reactive``: stops and turns back when it feels resistance, i.e. a felt force above
  ``reaction.force_threshold`` [N] for ``reaction.force_dwell`` [s], or the arm falling behind
  the intended speed (its speed along the path below ``reaction.lag_ratio`` of the intended hand
  speed for ``reaction.lag_dwell`` [s], after ``reaction.grace`` [s] into the move; with
  ``reaction.follow_pace`` below ``lag_ratio`` of the arm's own top speed so far in the move, and
  with ``reaction.lead_max`` the hand waits for an arm that lags it by more than that). It then eases
  off (the hand goes back to ``reaction.back_off`` [m] behind the tool point at
  ``reaction.back_off_speed`` [m/s]), pauses ``reaction.pause`` [s] and goes on with the next move:
  a different direction or the way back. This is what the paper's operator does when the damping
  rises ("the operator has to change or stop the path while he feels the increase").
* ``stubborn``: ignores resistance and keeps pushing; after ``patience`` [s] without progress it
  goes on with the next move.

Every operator also does what a person at a robot does when the arm locks under the hand (the
brake engaged: a cut link, a restarted controller; the controller then wants the enabling
switch pressed anew, services/position/core.py ``GuidingLatch``): after ``regrip.notice`` [s]
braked it lets go of the handle (and the switch), waits ``regrip.release`` [s] and grips again
where the tool is, going on with the move it was making (``regrip.enabled`` False: it keeps
holding). A brake within ``regrip.grace`` [s] of gripping does not count yet: the controller
needs a moment to see the switch pressed.

The felt force is the contact force's component along the hand's path (how hard the hand pushes
the way it wants to go). Every operator's hand pushes at most ``max_force`` [N]: when the felt
force reaches it the anchor does not advance (a human cannot push harder), so a blocked arm is
never pulled with an unbounded spring force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from contracts.fields import FORCE_MAX, POSITION_MAX, TIME_MAX, Finite, NonNeg, Pos, Strict
from services.common.config import DEPLOY_DIR, ConfigError, load_model
from services.common.robot import fk2, ik2

Vec = tuple[float, float]
SCENARIO_DIR = DEPLOY_DIR / "scenarios"
DEFAULT_SCENARIO = SCENARIO_DIR / "guide.yaml"
ARC_STEP = math.radians(1.0)  # rad of the larger joint travel per polyline vertex of an arc
MIN_SPEED = 0.01  # m/s: below this intended speed the lag criterion does not apply
REPEAT_MAX = 1_000_000  # loops a scenario may ask for (0 in the file: endless)


class Reaction(Strict):
    """What a reactive operator counts as resistance, and how it backs off."""

    force_threshold: Pos = 25.0  # N, felt contact force
    force_dwell: NonNeg = 0.06  # s the force must stay above the threshold
    lag_ratio: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.3  # of the intended speed
    lag_dwell: NonNeg = 0.15  # s the arm must stay that slow
    grace: NonNeg = 0.5  # s into a move before either counts (setting the arm in motion takes effort)
    back_off: NonNeg = 0.02  # m behind the tool point the hand goes back to
    back_off_speed: Pos = 0.3  # m/s, a quick easing-off
    back_off_accel: Pos = 3.0  # m/s^2
    pause: NonNeg = 0.3  # s at rest after backing off
    #: the lag criterion compares the arm's speed with its pace (its top speed so far in the move,
    #: at most the intended speed) instead of the intended hand speed: a hand faster than the arm
    #: can follow slows to the arm's pace and reacts when the arm slows below it
    follow_pace: bool = False
    #: m: when > 0, the hand runs at most this far ahead of the tool point along its path (there it
    #: moves at the arm's speed), so the grip stretches no further than pulling the arm needs
    lead_max: NonNeg = 0.0


class Regrip(Strict):
    """How the operator answers a braked arm: let go, wait, grip again (see the module docstring)."""

    enabled: bool = True
    notice: NonNeg = 0.05  # s braked before the operator reacts (a human feels the arm lock)
    release: Pos = 0.2  # s the handle and its enabling switch stay released
    grace: NonNeg = 0.3  # s after gripping before a brake counts again
    give_up: bool = False  # after gripping again, go on with the next move (not the interrupted one)


class Move(Strict):
    """One move of the hand: exactly one of ``to`` (offset from the starting tool point [m]),
    ``at`` (base-frame point [m]) or ``joints_deg`` (the tool point at those joint angles [deg],
    reached along the joint-space arc). ``speed`` [m/s] overrides the scenario's hand speed,
    ``react`` False makes a reactive operator ignore resistance on this move, ``pause`` [s] is a
    rest at its end, ``label`` names it in logs and reports."""

    to: tuple[Finite, Finite] | None = None
    at: tuple[Finite, Finite] | None = None
    joints_deg: tuple[Finite, Finite] | None = None
    speed: Pos | None = None
    react: bool = True
    pause: NonNeg = 0.0
    label: str = ""

    @model_validator(mode="after")
    def _one_target(self) -> Move:
        n = sum(v is not None for v in (self.to, self.at, self.joints_deg))
        if n != 1:
            raise ValueError("a move needs exactly one of 'to', 'at' or 'joints_deg'")
        return self


class Scenario(Strict):
    """An operator script (a data file in ``deploy/scenarios/``).

    ``waypoints`` (offsets [m]) is the short form of ``moves`` with only ``to``. ``q0_deg`` and
    ``duration`` [s] are the start pose and run length the experiment runner uses with it;
    ``engage`` False is an operator who never touches the handle (replay and tracking runs).
    ``repeat``: how many times the operator plays the moves (0: over and over until the run
    ends); a loop starts where the last one's final move left the hand, and ``hold`` comes only
    after the last loop.
    """

    name: str
    description: str = ""
    behaviour: Literal["scripted", "reactive", "stubborn"] = "scripted"
    engage: bool = True
    start_delay: NonNeg = 0.4  # s of plant time before the hand grips (it also waits for the tare)
    hand_speed: Pos = 0.08  # m/s along a move's path (a move's own speed overrides it)
    hand_accel: Pos = 0.4  # m/s^2 of the trapezoidal speed profile
    max_force: Pos = 80.0  # N: the hardest the hand pushes along its path
    patience: NonNeg = 1.0  # s pushing at max_force without progress before the next move
    hold: NonNeg = 0.5  # s the hand stays gripped at rest after the last move
    waypoints: list[tuple[Finite, Finite]] = []
    moves: list[Move] = []
    repeat: Annotated[int, Field(ge=0, le=REPEAT_MAX)] = 1
    reaction: Reaction = Reaction()
    regrip: Regrip = Regrip()
    q0_deg: tuple[Finite, Finite] | None = None
    duration: Pos | None = None

    @model_validator(mode="after")
    def _has_moves(self) -> Scenario:
        if self.engage and not (self.waypoints or self.moves):
            raise ValueError("an engaging scenario needs 'moves' or 'waypoints'")
        if self.waypoints and self.moves:
            raise ValueError("give either 'moves' or 'waypoints', not both")
        return self

    def all_moves(self) -> list[Move]:
        """The moves, with ``waypoints`` expanded."""
        return list(self.moves) or [Move(to=w) for w in self.waypoints]


def load_scenario(path: Path | str = DEFAULT_SCENARIO) -> Scenario:
    """Load a scenario YAML (errors name the file and the field)."""
    return load_model(path, Scenario)


def resolve_scenario(name_or_path: str) -> Path:
    """A scenario file: a path, or a name in ``deploy/scenarios/`` (with or without ``.yaml``)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    q = SCENARIO_DIR / (name_or_path if name_or_path.endswith(".yaml") else f"{name_or_path}.yaml")
    return q if q.is_file() else p


def scenario_names() -> list[str]:
    """Names of the scenarios shipped in ``deploy/scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def check_scenario(name_or_path: str) -> Path:
    """The scenario file for ``name_or_path``, loaded once to validate it; raises ConfigError
    naming the scenarios there are when it is neither a file nor a shipped scenario."""
    p = resolve_scenario(name_or_path)
    if not p.is_file():
        raise ConfigError(f"no scenario {name_or_path!r}: give a YAML file or one of {', '.join(scenario_names())}")
    load_scenario(p)
    return p


@dataclass(slots=True)
class HandOutput:
    """Anchor position [m], velocity [m/s], gripping, and whether the script has finished."""

    anchor: Vec
    velocity: Vec
    engaged: bool
    done: bool


@dataclass(slots=True)
class Reacted:
    """One reaction of the operator: time [s], where the tool was [m], why, and the move index."""

    t: float
    tool: Vec
    reason: str
    move: int


class Phase(Enum):
    """What the hand is doing."""

    WAIT = "wait"
    MOVE = "move"
    BACK_OFF = "back_off"
    PAUSE = "pause"
    HOLD = "hold"
    RELEASED = "released"  # let go of a braked arm, about to grip again
    DONE = "done"


@dataclass
class _Path:
    """A polyline with cumulative arc lengths, followed at a trapezoidal speed profile."""

    pts: list[Vec]
    cum: list[float] = field(default_factory=list)
    speed: float = 0.1
    accel: float = 0.4

    def __post_init__(self) -> None:
        self.cum = [0.0]
        for a, b in zip(self.pts, self.pts[1:], strict=False):
            self.cum.append(self.cum[-1] + math.hypot(b[0] - a[0], b[1] - a[1]))

    @property
    def length(self) -> float:
        """Arc length [m]."""
        return self.cum[-1]

    def at(self, s: float) -> tuple[Vec, Vec]:
        """Point [m] and unit tangent at arc length ``s`` [m]."""
        s = min(max(s, 0.0), self.length)
        i = 0
        while i < len(self.cum) - 2 and self.cum[i + 1] < s:
            i += 1
        a, b = self.pts[i], self.pts[min(i + 1, len(self.pts) - 1)]
        seg = self.cum[min(i + 1, len(self.cum) - 1)] - self.cum[i]
        if seg <= 0.0:
            return a, (0.0, 0.0)
        u = (s - self.cum[i]) / seg
        d = ((b[0] - a[0]) / seg, (b[1] - a[1]) / seg)
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])), d

    def planned_speed(self, s: float, v: float, dt: float) -> float:
        """Next speed [m/s] from ``v``: accelerate to the cruise speed, brake to stop at the end."""
        brake = math.sqrt(max(2.0 * self.accel * (self.length - s), 0.0))
        return max(0.0, min(v + self.accel * dt, self.speed, brake))


class Operator:
    """Plays a :class:`Scenario` from the tool position it first sees.

    ``lengths`` [m] are the arm's link lengths (to draw joint-space arcs). :meth:`step` takes the
    time [s], the tool point [m] and the force the hand feels [N] (the contact force on the tool).
    """

    def __init__(self, scenario: Scenario, lengths: Vec = (0.325, 0.275)) -> None:
        self.sc = scenario
        self.l1, self.l2 = lengths
        self.moves = scenario.all_moves()
        self.origin: Vec | None = None
        self.phase = Phase.WAIT
        self.reactions: list[Reacted] = []
        self.move_index = -1
        self.loop = 0  # loops of the moves completed
        self._path: _Path | None = None
        self._s = 0.0  # arc length along the path [m]
        self._v = 0.0  # planned speed [m/s]
        self._anchor: Vec = (0.0, 0.0)
        self._t_prev: float | None = None
        self._t_phase = 0.0  # when the current phase began [s]
        self._t_force = -1.0  # since when the force is above the threshold (-1: it is not)
        self._t_lag = -1.0  # since when the arm lags (-1: it does not)
        self._t_stall = -1.0  # since when the hand cannot advance (-1: it can)
        self._tool_prev: Vec | None = None
        self._tool_v: Vec = (0.0, 0.0)
        self._along = 0.0  # the arm's speed along the move's path [m/s]
        self._pace = 0.0  # the arm's top speed along the path so far in the move [m/s]
        self._pause_end = 0.0
        self._hold_end = 0.0
        self._last = HandOutput((0.0, 0.0), (0.0, 0.0), False, False)  # before any valid step: not gripping
        self.releases: list[float] = []  # times [s] it let go of a braked arm
        self._t_grip = 0.0  # when it last gripped [s]
        self._t_braked = -1.0  # since when the arm is braked under the hand (-1: it is not)
        self._regrip_at = 0.0
        self._resume = Phase.MOVE  # what it was doing when it let go

    # ------------------------------------------------------------------ planning
    def _target(self, m: Move, start: Vec) -> list[Vec]:
        assert self.origin is not None
        if m.to is not None:
            return [start, (self.origin[0] + m.to[0], self.origin[1] + m.to[1])]
        if m.at is not None:
            return [start, (m.at[0], m.at[1])]
        assert m.joints_deg is not None
        q1t, q2t = math.radians(m.joints_deg[0]), math.radians(m.joints_deg[1])
        q1s, q2s = ik2(start[0], start[1], self.l1, self.l2, 1.0 if q2t >= 0 else -1.0)
        q1t = q1s + math.atan2(math.sin(q1t - q1s), math.cos(q1t - q1s)) if abs(q1t - q1s) <= math.pi else q1t
        n = max(2, math.ceil(max(abs(q1t - q1s), abs(q2t - q2s)) / ARC_STEP) + 1)
        pts = [start]
        for i in range(1, n):
            lam = i / (n - 1)
            pts.append(fk2(q1s + lam * (q1t - q1s), q2s + lam * (q2t - q2s), self.l1, self.l2))
        return pts

    def _start_move(self, i: int, t: float) -> None:
        if i >= len(self.moves) and (self.sc.repeat == 0 or self.loop + 1 < self.sc.repeat):
            self.loop, i = self.loop + 1, 0  # the moves again, from where the hand is
        self.move_index = i
        if i >= len(self.moves):
            self.phase, self._hold_end = Phase.HOLD, t + self.sc.hold
            self._path = None
            return
        m = self.moves[i]
        self._path = _Path(self._target(m, self._anchor), speed=m.speed or self.sc.hand_speed, accel=self.sc.hand_accel)
        self.phase, self._t_phase = Phase.MOVE, t
        self._s = self._v = self._pace = 0.0
        self._t_force = self._t_lag = self._t_stall = -1.0

    def _start_back_off(self, t: float, tool: Vec, direction: Vec, reason: str) -> None:
        r = self.sc.reaction
        self.reactions.append(Reacted(t, tool, reason, self.move_index))
        back = (tool[0] - r.back_off * direction[0], tool[1] - r.back_off * direction[1])
        self._path = _Path([self._anchor, back], speed=r.back_off_speed, accel=r.back_off_accel)
        self.phase, self._t_phase = Phase.BACK_OFF, t
        self._s = self._v = 0.0

    # ------------------------------------------------------------------ stepping
    def step(self, t: float, tool: Vec, felt: Vec = (0.0, 0.0), ready: bool = True, braked: bool = False) -> HandOutput:
        """Anchor at time ``t`` [s] for the measured tool point ``tool`` [m] and felt force ``felt`` [N].

        ``ready``: the force sensor has tared; the operator grips only then (and not before
        ``start_delay``). ``braked``: the arm's brake is on (the operator lets go and grips again).

        Nonsense inputs (a time outside [0, TIME_MAX], a tool point beyond POSITION_MAX, a force
        beyond twice FORCE_MAX, NaN anywhere) change nothing: the hand stays where it was, at rest.
        """
        if not (
            0.0 <= t <= TIME_MAX
            and all(abs(x) <= POSITION_MAX for x in tool)
            and all(abs(f) <= 2 * FORCE_MAX for f in felt)
        ):
            return HandOutput(self._last.anchor, (0.0, 0.0), self._last.engaged, self._last.done)
        out = self._step(t, tool, felt, ready, braked)
        lim = POSITION_MAX  # the hand stays where a HandCommand can say it is (clamped: an absurd start pose)
        out.anchor = (min(max(out.anchor[0], -lim), lim), min(max(out.anchor[1], -lim), lim))
        self._last = out
        return out

    def _step(self, t: float, tool: Vec, felt: Vec, ready: bool, braked: bool) -> HandOutput:
        dt = 0.0 if self._t_prev is None else max(t - self._t_prev, 0.0)
        self._t_prev = t
        if self._tool_prev is not None and dt > 0.0:
            a = min(dt / 0.03, 1.0)  # ~30 ms perception filter on the arm's speed
            vx = (tool[0] - self._tool_prev[0]) / dt
            vy = (tool[1] - self._tool_prev[1]) / dt
            self._tool_v = (self._tool_v[0] + a * (vx - self._tool_v[0]), self._tool_v[1] + a * (vy - self._tool_v[1]))
        self._tool_prev = tool
        if self.origin is None:
            self.origin = tool
        if self.phase is Phase.WAIT:
            if not self.sc.engage or t < self.sc.start_delay or not ready:
                return HandOutput(tool, (0.0, 0.0), False, not self.sc.engage)
            self._anchor = tool
            self._t_grip = t
            self._start_move(0, t)
        if self.phase is Phase.DONE:
            return HandOutput(tool, (0.0, 0.0), False, True)
        if self.phase is Phase.RELEASED:
            if t < self._regrip_at:
                return HandOutput(tool, (0.0, 0.0), False, False)
            self._grip_again(t, tool)
            return self._hold_output()
        if self._feels_brake(t, braked):
            self.releases.append(t)
            self._resume, self.phase, self._regrip_at = self.phase, Phase.RELEASED, t + self.sc.regrip.release
            return HandOutput(tool, (0.0, 0.0), False, False)
        if self.phase is Phase.HOLD:
            if t >= self._hold_end:
                self.phase = Phase.DONE
                return HandOutput(tool, (0.0, 0.0), False, True)
            return HandOutput(self._anchor, (0.0, 0.0), True, False)
        if self.phase is Phase.PAUSE:
            if t >= self._pause_end:
                self._start_move(self.move_index + 1, t)
                return self._advance(t, 0.0, tool, felt) if self._moving() else self._hold_output()
            return HandOutput(self._anchor, (0.0, 0.0), True, False)
        return self._advance(t, dt, tool, felt)

    def _feels_brake(self, t: float, braked: bool) -> bool:
        """True once the arm has been braked under the gripping hand for ``regrip.notice``."""
        rg = self.sc.regrip
        if not (rg.enabled and braked and t - self._t_grip >= rg.grace):
            self._t_braked = -1.0
            return False
        if self._t_braked < 0:
            self._t_braked = t
        return t - self._t_braked >= rg.notice

    def _grip_again(self, t: float, tool: Vec) -> None:
        """Grip where the tool is and go on: the interrupted move again from here (after a back-off:
        the next move), or the rest of the pause or hold."""
        self._anchor, self._t_grip, self._t_braked = tool, t, -1.0
        if self._resume is Phase.MOVE:
            self._start_move(self.move_index + (1 if self.sc.regrip.give_up else 0), t)
        elif self._resume is Phase.BACK_OFF:
            self._start_move(self.move_index + 1, t)
        else:
            self.phase = self._resume

    def _moving(self) -> bool:
        return self.phase is Phase.MOVE

    def _hold_output(self) -> HandOutput:
        return HandOutput(self._anchor, (0.0, 0.0), True, False)

    def _advance(self, t: float, dt: float, tool: Vec, felt: Vec) -> HandOutput:
        path = self._path
        assert path is not None
        _, direction = path.at(self._s)
        f = felt[0] * direction[0] + felt[1] * direction[1]  # how hard the hand pushes along its path
        if self.phase is Phase.MOVE and self._resists(t, tool, f, direction):
            return self._hold_output()
        v_plan = path.planned_speed(self._s, self._v, dt)
        self._v = v_plan
        pushing_out = self.phase is Phase.MOVE and f >= self.sc.max_force
        if pushing_out:  # pushing as hard as the hand can: the anchor does not advance
            v = 0.0
            if self._t_stall < 0:
                self._t_stall = t
        else:
            v = v_plan
            self._t_stall = -1.0
            if self.phase is Phase.MOVE and self.sc.reaction.lead_max > 0.0:
                v = self._paced(v, tool, direction)
        self._s = min(self._s + v * dt, path.length)
        self._anchor, direction = path.at(self._s)
        if self.phase is Phase.MOVE and self._t_stall >= 0 and t - self._t_stall >= self.sc.patience:
            self._finish_phase(t)  # gives up on this push
        elif self._s >= path.length - 1e-9:
            self._finish_phase(t)
        vel = (v * direction[0], v * direction[1]) if self.phase in (Phase.MOVE, Phase.BACK_OFF) else (0.0, 0.0)
        return HandOutput(self._anchor, vel, True, False)

    def _paced(self, v: float, tool: Vec, direction: Vec) -> float:
        """The hand's speed [m/s] on a reactive move: ``v``, or the arm's speed along the path once
        the hand is ``reaction.lead_max`` ahead of the tool point (it waits for the arm)."""
        if self.sc.behaviour != "reactive" or not self.moves[self.move_index].react:
            return v
        lead = (self._anchor[0] - tool[0]) * direction[0] + (self._anchor[1] - tool[1]) * direction[1]
        if lead < self.sc.reaction.lead_max:
            return v
        return min(v, max(self._along, 0.0))

    def _finish_phase(self, t: float) -> None:
        pause = self.sc.reaction.pause if self.phase is Phase.BACK_OFF else self.moves[self.move_index].pause
        self.phase, self._pause_end = Phase.PAUSE, t + pause
        self._path = None

    def _resists(self, t: float, tool: Vec, f: float, direction: Vec) -> bool:
        """Reactive operator: True (and backing off) once the resistance criteria are met."""
        m = self.moves[self.move_index]
        if self.sc.behaviour != "reactive" or not m.react:
            return False
        r = self.sc.reaction
        if f > r.force_threshold:
            if self._t_force < 0:
                self._t_force = t
        else:
            self._t_force = -1.0
        along = self._tool_v[0] * direction[0] + self._tool_v[1] * direction[1]
        self._along = along
        intended = self._v
        if along > self._pace:
            self._pace = along
        ref = min(intended, self._pace) if r.follow_pace else intended
        lagging = t - self._t_phase >= r.grace and intended >= MIN_SPEED and along < r.lag_ratio * ref
        if lagging:
            if self._t_lag < 0:
                self._t_lag = t
        else:
            self._t_lag = -1.0
        if t - self._t_phase < r.grace:  # setting off takes effort: not resistance yet
            self._t_force = -1.0
        reason = ""
        if self._t_force >= 0 and t - self._t_force >= r.force_dwell:
            reason = f"felt {f:.1f} N for {t - self._t_force:.2f} s"
        elif self._t_lag >= 0 and t - self._t_lag >= r.lag_dwell:
            reason = f"arm at {along:.3f} m/s of {ref:.3f} m/s " + ("its pace" if r.follow_pace else "intended")
        if not reason:
            return False
        self._start_back_off(t, tool, direction, reason)
        return True


class PendantHand:
    """A person's hand on the web pendant, as the simulated hand's anchor (pure).

    The person holds the mouse button (the enabling switch) and drags a target; the hand grips
    the handle where the tool is and follows the target at most ``max_speed`` [m/s], never more
    than ``max_reach`` [m] ahead of the tool point, so the spring force on the arm stays bounded
    (K_h * max_reach: 1000 N/m * 0.04 m = 40 N, a firm push) and the arm visibly lags the cursor
    where the supervisor makes it heavy. A released button, a target older than ``stale_after``
    [s] of plant time, or a nonsense input lets go: the hand releases at the tool point (the
    impedance then stops the arm).
    """

    def __init__(self, max_speed: float = 0.5, max_reach: float = 0.04, stale_after: float = 0.5) -> None:
        if not (max_speed > 0 and max_reach > 0 and stale_after > 0):
            raise ValueError("max_speed, max_reach and stale_after must be > 0")
        self.max_speed = max_speed
        self.max_reach = max_reach
        self.stale_after = stale_after
        self._anchor: Vec | None = None  # None: not gripping
        self._t: float | None = None

    @property
    def gripping(self) -> bool:
        """The hand holds the handle."""
        return self._anchor is not None

    def step(self, t: float, tool: Vec, target: Vec | None, engaged: bool, target_time: float) -> HandOutput:
        """The anchor at plant time ``t`` [s] for the measured tool point ``tool`` [m] and the
        person's newest ``target`` [m] (``engaged``: button held; ``target_time`` [s]: its time)."""
        dt = 0.0 if self._t is None else min(max(t - self._t, 0.0), 0.1)
        ok = (
            0.0 <= t <= TIME_MAX
            and all(math.isfinite(x) and abs(x) <= POSITION_MAX for x in tool)
            and target is not None
            and all(math.isfinite(x) and abs(x) <= POSITION_MAX for x in target)
            and math.isfinite(target_time)
        )
        self._t = t if 0.0 <= t <= TIME_MAX else self._t
        if not ok or target is None or not engaged or t - target_time > self.stale_after:
            self._anchor = None
            safe = tool if all(math.isfinite(x) and abs(x) <= POSITION_MAX for x in tool) else (0.0, 0.0)
            return HandOutput(safe, (0.0, 0.0), False, False)
        if self._anchor is None:  # the grip: the hand takes the handle where it is
            self._anchor = tool
            return HandOutput(tool, (0.0, 0.0), True, False)
        # the wanted anchor: the target, at most max_reach ahead of the tool point
        dx, dy = target[0] - tool[0], target[1] - tool[1]
        d = math.hypot(dx, dy)
        if d > self.max_reach:
            dx, dy = dx * self.max_reach / d, dy * self.max_reach / d
        want = (tool[0] + dx, tool[1] + dy)
        # moved towards it at most max_speed * dt
        mx, my = want[0] - self._anchor[0], want[1] - self._anchor[1]
        m = math.hypot(mx, my)
        step = self.max_speed * dt
        if m > step:
            mx, my = mx * step / m, my * step / m
        old = self._anchor
        self._anchor = (old[0] + mx, old[1] + my)
        v = (mx / dt, my / dt) if dt > 0 else (0.0, 0.0)
        return HandOutput(self._anchor, v, True, False)
