"""What the page may ask the pendant: every websocket message validated, bounded and rate-limited.

Everything that comes from a browser is hostile until checked: a message is at most
:data:`MAX_MESSAGE_BYTES` long, must be one of the :data:`Request` models exactly (unknown
fields, NaN, out-of-range numbers and names that are not plain file names are refused), and a
connection may send at most :data:`RATE` messages per second (a token bucket with
:data:`BURST`); whatever fails is dropped and counted, never acted upon, and the connection
stays open (a flood of them closes it).

What a request can do is limited by design (the page can only make the robot safer without the
enabling switch):

* ``stop``: brake, always allowed;
* ``hand``: the simulated hand, only while the page holds the mouse button (``engaged``) and
  only with a simulated plant (the operator service exists only there);
* ``replay``: hold-to-run — the replay runs only while the page keeps repeating the request
  (the replay button held, like an enabling switch); silence or ``release`` stops it;
* ``teach``: start/stop a recording (moves nothing);
* ``supervisor``: baseline or supervised, applied by the impedance service only with the FMU
  plant and only while nobody guides.
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from contracts.messages import PathName

#: Longest websocket message accepted [bytes] (the longest valid one is ~120 bytes).
MAX_MESSAGE_BYTES = 512
#: Messages per second a connection may send on average, and the burst it may save up.
RATE = 100.0
BURST = 50.0
#: Refused messages (invalid or over the rate) after which a connection is closed.
MAX_REFUSED = 1000
#: Largest |x|, |y| a hand target may have [m] (the workspace is within 0.6 m of the base).
REACH = 2.0


class _Req(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)  # no "0.1" for 0.1, no "yes" for true


class StopReq(_Req):
    """Brake now."""

    type: Literal["stop"]


class HandReq(_Req):
    """The mouse on the workspace: target (x, y) [m] in the base frame; ``engaged``: button held."""

    type: Literal["hand"]
    x: Annotated[float, Field(ge=-REACH, le=REACH, allow_inf_nan=False)]
    y: Annotated[float, Field(ge=-REACH, le=REACH, allow_inf_nan=False)]
    engaged: bool


class TeachReq(_Req):
    """Start or stop recording a taught path ``name``."""

    type: Literal["teach"]
    action: Literal["start", "stop"]
    name: PathName = "path"


class ReplayReq(_Req):
    """Replay taught path ``name`` at ``speed`` (0.1-4) while repeated (hold-to-run)."""

    type: Literal["replay"]
    name: PathName
    speed: Annotated[float, Field(ge=0.1, le=4.0, allow_inf_nan=False)] = 1.0


class ReleaseReq(_Req):
    """The replay button was let go."""

    type: Literal["release"]


class SupervisorReq(_Req):
    """Supervision on, or the baseline."""

    type: Literal["supervisor"]
    on: bool


Request = Annotated[StopReq | HandReq | TeachReq | ReplayReq | ReleaseReq | SupervisorReq, Field(discriminator="type")]
_ADAPTER: TypeAdapter[Request] = TypeAdapter(Request)


def parse(text: str | bytes) -> Request | None:
    """The request in ``text``, or None if it is too long or not exactly one valid request."""
    if len(text) > MAX_MESSAGE_BYTES:
        return None
    try:
        return _ADAPTER.validate_json(text)
    except ValidationError:
        return None


class RateLimit:
    """Token bucket: ``rate`` [1/s] on average, ``burst`` at once; :meth:`allow` spends one token."""

    def __init__(self, rate: float = RATE, burst: float = BURST) -> None:
        if not (rate > 0 and burst >= 1 and math.isfinite(rate) and math.isfinite(burst)):
            raise ValueError("rate must be > 0 and burst >= 1")
        self.rate, self.burst = rate, burst
        self._tokens = burst
        self._t = time.monotonic()

    def allow(self, now: float | None = None) -> bool:
        """Spend a token if there is one (``now``: monotonic time [s], default the clock)."""
        t = time.monotonic() if now is None else now
        self._tokens = min(self.burst, self._tokens + max(0.0, t - self._t) * self.rate)
        self._t = t
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
