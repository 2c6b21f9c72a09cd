"""A chain stage's output, stamped from the message it answers.

Every stage of the hand chain computes its output from one input message and publishes it with
that input's ``seq`` (so the receivers pair the two by cycle), a ``time`` [s] at or after the
input's, and the epoch of the run the node is in. :func:`reply` stamps it so.
"""

from __future__ import annotations

from typing import Any, TypeVar

from contracts import Message, built

M = TypeVar("M", bound=Message)


def reply(model: type[M], epoch: int, to: Message, after: float = 0.0, **fields: Any) -> M:
    """``model`` answering ``to``: its ``seq``, its ``time`` plus ``after`` [s] (the time the
    output is for), run ``epoch``, and ``fields``. Built without validation
    (:func:`contracts.built`): the stage's core bounds every figure, each receiver validates the
    message on decode."""
    time = to.time + after if after else to.time
    return built(model, epoch=epoch, seq=to.seq, time=time, **fields)
