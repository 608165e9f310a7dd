"""Serial link through pyserial: any port name or pyserial URL (socket://, rfc2217://, ...)."""

from __future__ import annotations

import serial

from ..protocol.uart import frame

READ_TIMEOUT_S = 0.02


class SerialLinkError(OSError):
    pass


class SerialLink:
    kind = "uart"

    def __init__(self, port: str, baud: int = 3_000_000):
        self.port_name = port
        try:
            self.port = serial.serial_for_url(port, baudrate=baud, timeout=READ_TIMEOUT_S,
                                              write_timeout=1.0)  # fmt: skip
        except (serial.SerialException, ValueError) as e:
            raise SerialLinkError(f"cannot open serial port {port!r}: {e}") from e

    def read(self) -> bytes:
        """Whatever arrived, waiting at most READ_TIMEOUT_S for the first byte."""
        try:
            waiting = self.port.in_waiting
            return self.port.read(max(1, min(waiting, 1 << 16)))
        except (serial.SerialException, OSError) as e:  # a vanished port raises either
            raise SerialLinkError(f"serial port {self.port_name!r} failed: {e}") from e

    def send_message(self, message: bytes) -> None:
        self.write(frame(message))

    def write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except (serial.SerialException, OSError) as e:  # a vanished port raises either
            raise SerialLinkError(f"serial port {self.port_name!r} failed: {e}") from e

    def close(self) -> None:
        self.port.close()
