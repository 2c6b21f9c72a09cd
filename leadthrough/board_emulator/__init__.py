"""The FMU-backed board emulator: plays the robot's board over UDP (``python -m leadthrough.board_emulator``)."""
