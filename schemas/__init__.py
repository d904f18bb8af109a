"""Message types, the MessagePack codec and the key expressions. Nothing else lives here."""

from schemas.codec import Array, SchemaError, decode, encode, now_ns, peek, to_plain
from schemas.messages import *  # noqa: F401,F403
from schemas.messages import ALL_MESSAGES, BY_TAG, AnyMessage, Message

__all__ = ["Array", "SchemaError", "decode", "encode", "now_ns", "peek", "to_plain",
           "ALL_MESSAGES", "BY_TAG", "AnyMessage", "Message"]
