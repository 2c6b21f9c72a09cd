"""The paper's experiments on the distributed system: runner, analysis, teach and replay, demo."""
