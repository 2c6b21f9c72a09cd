"""Write one JSON Schema per message (``leadthrough contracts export DIR``)."""

from __future__ import annotations

import json
from pathlib import Path

from contracts.messages import MESSAGES

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"


def schema_text(name: str) -> str:
    """The JSON Schema of message ``name`` as stable, pretty-printed text."""
    return json.dumps(MESSAGES[name].model_json_schema(), indent=2, sort_keys=True) + "\n"


def export_schemas(directory: Path | str = SCHEMA_DIR) -> list[Path]:
    """Write ``<Name>.schema.json`` for every message into ``directory``; return the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in MESSAGES:
        p = out / f"{name}.schema.json"
        p.write_text(schema_text(name), encoding="utf-8")
        paths.append(p)
    return paths
