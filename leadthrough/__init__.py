"""leadthrough, the application layer: the CLI, the paper's experiments, the report, the
stability check and the tools (board emulator, isolated deploy copies).

It stands on top of everything: it may import ``services``, ``plant_fmu`` and ``contracts``;
nothing below imports it.
"""
