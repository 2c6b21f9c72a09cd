"""``python -m leadthrough.board_emulator``: ``leadthrough board-emulator`` as the child process
``leadthrough up`` starts; it stops when its parent does."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from leadthrough.board_emulator.command import add_arguments, run_cli
from leadthrough.cli import run_command


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m leadthrough.board_emulator``: the same as ``leadthrough board-emulator``."""
    p = argparse.ArgumentParser(prog="leadthrough board-emulator", description="The robot's board, emulated.")
    add_arguments(p)
    args = p.parse_args(argv)
    from services.runtime.process import die_with_parent

    die_with_parent()  # started by `leadthrough up`: stop with it
    return run_command(run_cli, args, "board-emulator")


if __name__ == "__main__":
    sys.exit(main())
