"""Per-run options shared by the launcher and every service process (one argument set for all)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, fields


@dataclass
class ServiceOptions:
    """Per-run settings: plant duration [s] (0 = forever), recording path, operator scenario,
    noise seed, initial joint angles [rad], supervisor on/off, folder for state kept across
    service restarts; the replay service's trajectory file and speed factor; services started
    for this run beside the deploy file's (the plant waits for them too)."""

    duration: float = 0.0
    record: str | None = None
    scenario: str | None = None
    seed: int = 0
    q0: tuple[float, float] | None = None
    supervisor: bool = True
    state_dir: str = "out/state"
    trajectory: str | None = None
    speed: float = 1.0
    expect: tuple[str, ...] = ()

    def to_args(self) -> list[str]:
        """Command-line form, parsed back by :func:`add_service_arguments`."""
        out = [
            "--duration",
            repr(self.duration),
            "--seed",
            str(self.seed),
            "--supervisor",
            "on" if self.supervisor else "off",
            "--state-dir",
            self.state_dir,
        ]
        if self.record:
            out += ["--record", self.record]
        if self.scenario:
            out += ["--scenario", self.scenario]
        if self.q0 is not None:
            out.append(f"--q0={self.q0[0]!r},{self.q0[1]!r}")  # one token: a negative Q1 is not an option
        if self.trajectory:
            out += ["--trajectory", self.trajectory, "--speed", repr(self.speed)]
        for name in self.expect:
            out += ["--expect", name]
        return out


def _number(text: str) -> float:
    """A finite float (argparse turns the ValueError into a one-line usage error)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def _q0(text: str) -> tuple[float, float]:
    parts = [_number(p) for p in text.split(",")]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError("--q0 takes two joint angles in rad: Q1,Q2")
    return parts[0], parts[1]


def speed_factor(text: str) -> float:
    """A playback speed factor in (0, 100]."""
    v = _number(text)
    if not 0 < v <= 100:
        raise argparse.ArgumentTypeError(f"must be in (0, 100], got {text}")
    return v


def duration(text: str) -> float:
    """A plant time [s] in [0, 1e6] (0: until stopped)."""
    v = _number(text)
    if not 0 <= v <= 1e6:
        raise argparse.ArgumentTypeError(f"must be a plant time in [0, 1e6] s (0 = until stopped), got {text}")
    return v


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [``lo``, ``hi``], else one clear line."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {text}")
        return v

    return parse


seed = int_in(0, 2**32 - 1)


def add_service_arguments(p: argparse.ArgumentParser) -> None:
    """Add the run options to a parser."""
    p.add_argument("--duration", type=duration, default=0.0, help="plant time to run [s]; 0 = until stopped")
    p.add_argument("--record", default=None, help="MCAP file the recorder writes")
    p.add_argument("--scenario", default=None, help="operator scenario YAML")
    p.add_argument("--seed", type=seed, default=0, help="sensor-noise seed of the FMU plant")
    p.add_argument("--q0", type=_q0, default=None, help="initial joint angles Q1,Q2 [rad] (FMU plant)")
    p.add_argument("--supervisor", choices=["on", "off"], default="on", help="off: conventional impedance control")
    p.add_argument("--state-dir", default="out/state", help="folder for state kept across service restarts")
    p.add_argument("--trajectory", default=None, help="replay service: JSON joint trajectory to play")
    p.add_argument("--speed", type=speed_factor, default=1.0, help="replay service: playback speed factor (> 0)")
    p.add_argument(
        "--expect", action="append", default=[], help="a service started for this run (the plant waits for it)"
    )


def service_options(ns: argparse.Namespace) -> ServiceOptions:
    """ServiceOptions from arguments parsed with :func:`add_service_arguments`: each field is
    the argument of its name, ``--supervisor`` on/off as a bool, the ``--expect`` list a tuple."""
    given = {f.name: getattr(ns, f.name) for f in fields(ServiceOptions)}
    return ServiceOptions(**{**given, "supervisor": ns.supervisor == "on", "expect": tuple(ns.expect)})
