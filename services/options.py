"""Run options shared by the launcher and every service process (one argument set for all)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass


@dataclass
class RunOptions:
    """Per-run settings: plant duration [s] (0 = forever), recording path, operator scenario,
    noise seed, initial joint angles [rad], supervisor on/off, folder for state kept across
    service restarts."""

    duration: float = 0.0
    record: str | None = None
    scenario: str | None = None
    seed: int = 0
    q0: tuple[float, float] | None = None
    supervisor: bool = True
    state_dir: str = "out/state"

    def to_args(self) -> list[str]:
        """Command-line form, parsed back by :func:`add_run_arguments`."""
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
        return out


def _q0(text: str) -> tuple[float, float]:
    parts = [float(p) for p in text.split(",")]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError("--q0 takes two joint angles in rad: Q1,Q2")
    return parts[0], parts[1]


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Add the run options to a parser."""
    p.add_argument("--duration", type=float, default=0.0, help="plant time to run [s]; 0 = until stopped")
    p.add_argument("--record", default=None, help="MCAP file the recorder writes")
    p.add_argument("--scenario", default=None, help="operator scenario YAML")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed of the FMU plant")
    p.add_argument("--q0", type=_q0, default=None, help="initial joint angles Q1,Q2 [rad] (FMU plant)")
    p.add_argument("--supervisor", choices=["on", "off"], default="on", help="off: conventional impedance control")
    p.add_argument("--state-dir", default="out/state", help="folder for state kept across service restarts")


def run_options(ns: argparse.Namespace) -> RunOptions:
    """RunOptions from parsed arguments."""
    return RunOptions(
        duration=ns.duration,
        record=ns.record,
        scenario=ns.scenario,
        seed=ns.seed,
        q0=ns.q0,
        supervisor=ns.supervisor == "on",
        state_dir=ns.state_dir,
    )
