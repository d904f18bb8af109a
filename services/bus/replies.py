"""The replies a service keeps for retries, bounded in count and in bytes."""

from __future__ import annotations

from collections import OrderedDict
from typing import Hashable

MAX_REPLIES = 64
MAX_BYTES = 32 * 1024 * 1024  # about five PhoXi frames: the retries that matter are the last few


class ReplyCache:
    """Encoded replies by request fingerprint, oldest dropped first. A retry (the same request
    again) is answered from here, so a motion is executed at most once; the bytes bound keeps
    a flood of big requests (a 50 MB Ping's 50 MB Pong) from holding memory, and a reply
    bigger than the whole bound is not kept at all."""

    def __init__(self, max_items: int = MAX_REPLIES, max_bytes: int = MAX_BYTES):
        self.max_items, self.max_bytes = max_items, max_bytes
        self._replies: OrderedDict[Hashable, bytes] = OrderedDict()
        self.nbytes = 0

    def __len__(self) -> int:
        return len(self._replies)

    def get(self, key: Hashable) -> bytes | None:
        return self._replies.get(key)

    def put(self, key: Hashable, payload: bytes) -> None:
        old = self._replies.pop(key, None)
        if old is not None:
            self.nbytes -= len(old)
        if len(payload) > self.max_bytes:
            return
        self._replies[key] = payload
        self.nbytes += len(payload)
        while len(self._replies) > self.max_items or self.nbytes > self.max_bytes:
            self.nbytes -= len(self._replies.popitem(last=False)[1])
