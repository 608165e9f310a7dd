"""UART framing (SPEC 3): COBS-encoded messages, each ended by one 0x00.

`UartDecoder` accepts bytes in any chunking and never raises on bad input:
each delimited frame gets exactly one verdict, counted in `counts`.
"""

from __future__ import annotations

from collections import Counter

from cobs import cobs

from .messages import MAX_MESSAGE, Header, Message, ProtocolError, VerdictCounts, decode

Received = tuple[Header, Message]

DELIMITER = b"\x00"
MAX_ENCODED = MAX_MESSAGE + (MAX_MESSAGE + 253) // 254  # without the delimiter: 1029


def frame(message: bytes) -> bytes:
    """Message bytes -> UART wire bytes."""
    return cobs.encode(message) + DELIMITER


class UartDecoder(VerdictCounts):
    """Streaming UART decoder: feed() bytes, get accepted messages back.

    `counts` holds one entry per verdict of SPEC 3 (`ok`, `crc`, ...),
    `bytes_skipped` every byte not part of an accepted frame.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False  # inside an oversize run, until the next delimiter
        self.counts: Counter[str] = Counter()
        self.bytes_skipped = 0
        self.bytes_in = 0
        self.unknown_versions: dict[int, int] = {}  # node -> version seen
        self.last_error: str = ""

    def pending(self) -> int:
        """Bytes held waiting for a delimiter."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview, t_host: float = float("nan")) -> list[Received]:
        self.bytes_in += len(data)
        self._buf += data
        if DELIMITER[0] not in data:
            self._check_oversize()
            return []
        parts = self._buf.split(DELIMITER)
        self._buf = parts.pop()
        out: list[Received] = []
        for part in parts:
            if self._discarding:
                self._discarding = False
                self.bytes_skipped += len(part) + 1
                continue
            if not part:
                continue  # idle delimiter
            msg = self._frame(part, t_host)
            if msg is not None:
                out.append(msg)
        self._check_oversize()
        return out

    def _check_oversize(self) -> None:
        if len(self._buf) > MAX_ENCODED:
            if not self._discarding:
                self._reject("oversize", f"more than {MAX_ENCODED} bytes without a delimiter", 0)
            self.bytes_skipped += len(self._buf)
            self._buf = bytearray()
            self._discarding = True

    def _reject(self, verdict: str, detail: str, nbytes: int) -> None:
        self.counts[verdict] += 1
        self.bytes_skipped += nbytes
        self.last_error = f"{verdict}: {detail}"

    def _frame(self, part: bytearray, t_host: float) -> Received | None:
        if len(part) > MAX_ENCODED:
            self._reject("oversize", f"{len(part)} encoded bytes", len(part) + 1)
            return None
        try:
            raw = cobs.decode(part)
        except cobs.DecodeError as e:
            self._reject("cobs", str(e), len(part) + 1)
            return None
        try:
            got = decode(raw, t_host)
        except ProtocolError as e:
            if e.verdict == "unknown_version":
                self.unknown_versions[raw[2]] = raw[0]
            self._reject(e.verdict, str(e), len(part) + 1)
            return None
        self.counts["ok"] += 1
        return got

    def flush(self) -> None:
        """End of stream: whatever waits for a delimiter is a truncated frame (unless it
        is the rest of an oversize run, already given its verdict)."""
        if self._discarding:
            self.bytes_skipped += len(self._buf)
            self._buf = bytearray()
            self._discarding = False
        elif self._buf:
            self._reject("truncated", f"{len(self._buf)} bytes at end of stream", len(self._buf))
            self._buf = bytearray()
