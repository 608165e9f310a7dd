"""The rig wire protocol (protocol/SPEC.md): messages and their framing on each link."""

from .messages import (
    MAX_BATCH,
    MAX_MESSAGE,
    MAX_PAYLOAD,
    VERSION,
    Ack,
    AckResult,
    Command,
    DeviceInfo,
    Message,
    MsgType,
    Opcode,
    ProtocolError,
    SampleBatch,
    SensorPart,
    Status,
    TimesyncReq,
    TimesyncResp,
    decode,
    encode,
)
from .uart import UartDecoder, frame

__all__ = [
    "MAX_BATCH", "MAX_MESSAGE", "MAX_PAYLOAD", "VERSION", "Ack", "AckResult", "Command",
    "DeviceInfo", "Message", "MsgType", "Opcode", "ProtocolError", "SampleBatch", "SensorPart",
    "Status", "TimesyncReq", "TimesyncResp", "UartDecoder", "decode", "encode", "frame",
]  # fmt: skip
