"""JSON Schema of each message type (what the recorder writes as an MCAP channel schema)."""

from __future__ import annotations

import functools
import json
from typing import Any

import msgspec

from schemas.codec import type_name


@functools.lru_cache(maxsize=None)
def schema_bytes(t: Any) -> bytes:
    """The JSON Schema (draft 2020-12) of a message type or union, as UTF-8 JSON.

    `bytes` fields (array data) are MessagePack bin on the wire; JSON Schema has no binary type,
    so they appear as base64 strings, as msgspec documents them.
    """
    s = msgspec.json.schema(t)
    s = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": type_name(t)} | s
    return json.dumps(s, sort_keys=True, separators=(",", ":")).encode()


def schema_name(t: Any) -> str:
    return "sgtm." + type_name(t).replace(" | ", "|")
