"""Serial link through pyserial: any port name or pyserial URL (socket://, rfc2217://, ...)."""

from __future__ import annotations

import select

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
            why = e.args[1] if len(e.args) > 1 and isinstance(e.args[1], str) else str(e)
            raise SerialLinkError(f"cannot open serial port {port!r}: {why}") from e
        # What waited in the port's buffers was sent before this session: start from live data.
        try:
            self.port.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass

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


class MultiSerialLink:
    """Several serial ports as one link: one port per disc. Reads return
    `[(channel, bytes), ...]`; a message to the nodes goes out on every port
    (each node takes what is addressed to it)."""

    kind = "uart"

    def __init__(self, ports: list[str], baud: int = 3_000_000):
        self.links: list[SerialLink] = []
        try:
            for p in ports:
                self.links.append(SerialLink(p, baud))
        except SerialLinkError:
            self.close()
            raise
        self.port_name = ", ".join(ports)

    def read(self) -> list[tuple[int, bytes]]:
        out = []
        try:
            for ch, link in enumerate(self.links):
                n = link.port.in_waiting
                if n:
                    out.append((ch, link.port.read(min(n, 1 << 16))))
            if not out:
                ready, _, _ = select.select([lk.port.fileno() for lk in self.links], [], [], READ_TIMEOUT_S)
                for ch, link in enumerate(self.links):
                    if link.port.fileno() in ready:
                        data = link.port.read(max(1, link.port.in_waiting))
                        if data:
                            out.append((ch, data))
        except (serial.SerialException, OSError, ValueError) as e:
            raise SerialLinkError(f"serial ports {self.port_name!r} failed: {e}") from e
        return out

    def send_message(self, message: bytes) -> None:
        for link in self.links:
            link.send_message(message)

    def close(self) -> None:
        for link in self.links:
            link.close()
