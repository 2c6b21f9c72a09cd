"""``leadthrough check-stability``: load the deploy, robot and gains files, run the check, report.

Exit status: 0 every loop passes, 1 any requirement fails (the table names loop and case),
2 unreadable or invalid input (a :class:`~services.common.config.ConfigError` naming file and
field; ``leadthrough/cli.py`` prints it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from leadthrough.gains import load_gains
from leadthrough.stability.check import Report, run_check, worst_cases
from leadthrough.stability.report import as_json, table
from leadthrough.stability.requirements import DEFAULT_REQUIREMENTS, load_requirements
from services.common.config import ConfigError
from services.common.deploy import DEFAULT_DEPLOY, load_deploy
from services.common.robot import load_robot


def check_files(
    deploy: Path | str | None = None,
    gains: Path | str | None = None,
    robot: Path | str | None = None,
    requirements: Path | str | None = None,
) -> Report:
    """Run the check on files (``None``: the deploy file's robot and gains, the default deploy file,
    ``deploy/requirements.yaml``)."""
    loaded = load_deploy(deploy if deploy is not None else DEFAULT_DEPLOY)
    gains_path = Path(gains).resolve() if gains is not None else loaded.gains_path
    robot_path = Path(robot).resolve() if robot is not None else loaded.robot_path
    req_path = Path(requirements).resolve() if requirements is not None else DEFAULT_REQUIREMENTS
    g = load_gains(gains_path)
    r = load_robot(robot_path)
    req = load_requirements(req_path)
    inputs = {
        "deploy": str(loaded.path),
        "gains": str(gains_path),
        "robot": str(robot_path),
        "requirements": str(req_path),
    }
    try:
        return run_check(r, g, loaded.deploy, req, inputs=inputs)
    except ConfigError:
        raise
    except (ValueError, ArithmeticError, np_linalg_error()) as exc:
        raise ConfigError(f"{gains_path}: cannot build the loop models from these values: {exc}") from exc


def np_linalg_error() -> type[Exception]:
    """numpy's LinAlgError (a singular model from degenerate inputs)."""
    import numpy as np

    return np.linalg.LinAlgError


def run(args: argparse.Namespace) -> int:
    """The subcommand: print the table (or JSON), optionally write plots; return the exit status."""
    report = check_files(
        getattr(args, "deploy", None),
        getattr(args, "gains", None),
        getattr(args, "robot", None),
        getattr(args, "requirements", None),
    )
    if getattr(args, "plots", None):
        from leadthrough.stability.plots import write_plots

        try:
            paths = write_plots(worst_cases(report), args.plots)
        except OSError as exc:
            raise ConfigError(f"{args.plots}: --plots: cannot write: {exc.strerror or exc}") from exc
        if not args.json:
            for p in paths:
                print(f"wrote {p}", file=sys.stderr)
    print(as_json(report) if getattr(args, "json", False) else table(report))
    return 0 if report.passed else 1
