"""The web teach pendant (``leadthrough pendant DEPLOY``): a bus client with its own certificate
and ACL (identity ``pendant`` in :mod:`contracts.graph`), a small ASGI server and one page.

* :mod:`leadthrough.pendant.bus`: the Zenoh side — the newest state, damping, force, hand,
  events and loop statistics, and the few control messages the pendant may publish;
* :mod:`leadthrough.pendant.controls`: what the page may ask, validated, bounded, rate-limited;
* :mod:`leadthrough.pendant.replay`: replaying a taught path through the replay service;
* :mod:`leadthrough.pendant.server`: the Starlette app (``/``, ``/api/state``, ``/ws``).
"""
