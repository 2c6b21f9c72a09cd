"""leadthrough services: each is a pure core (``core.py``) plus a thin Zenoh node."""
