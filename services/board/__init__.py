"""The robot's board: wire protocol, calibration, the gateway's link and the FMU-backed emulator."""
