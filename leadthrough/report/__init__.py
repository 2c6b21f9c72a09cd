"""``leadthrough report``: figures like the paper's and an index.md for a recorded run."""
