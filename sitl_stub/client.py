"""A minimal GCS peer for tests and tools: speaks to a stub vehicle over any Link.

It is deliberately thin (no retries, no state machine): send a message by name, drain and
keep what came back. Frames as in :mod:`gcs_formation.mavlink.messages`.
"""

from __future__ import annotations

import math
from typing import Any

from gcs_formation.mavlink.codec import MavCodec
from gcs_formation.mavlink.link import Addr, Link
from gcs_formation.mavlink.messages import Setpoint, setpoint_fields

NAN = math.nan


class GcsClient:
    """GCS side of one link (system id 255, component 190 like MAVProxy)."""

    def __init__(
        self,
        link: Link,
        target_system: int,
        addr: Addr | None = None,
        src_system: int = 255,
        src_component: int = 190,
    ) -> None:
        self.link = link
        self.addr = addr
        self.target = target_system
        self.codec = MavCodec(src_system, src_component)
        self.received: list[Any] = []

    def send(self, name: str, **fields: Any) -> None:
        self.link.send(self.codec.encode(name, fields), self.addr)

    def command(self, command: int, *params: float, target_system: int | None = None) -> None:
        """COMMAND_LONG with up to 7 params (missing ones are 0)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(
            "COMMAND_LONG",
            target_system=self.target if target_system is None else target_system,
            target_component=1,
            command=command,
            confirmation=0,
            param1=p[0],
            param2=p[1],
            param3=p[2],
            param4=p[3],
            param5=p[4],
            param6=p[5],
            param7=p[6],
        )

    def setpoint(self, sp: Setpoint, target_system: int | None = None) -> None:
        name, fields = setpoint_fields(sp, self.target if target_system is None else target_system)
        self.send(name, **fields)

    def send_raw(self, name: str, fields: dict[str, Any]) -> None:
        self.send(name, **fields)

    def drain(self) -> list[Any]:
        """Decode everything that arrived; also kept in :attr:`received`."""
        out: list[Any] = []
        while True:
            batch = self.link.recv(256)
            if not batch:
                break
            for data, _ in batch:
                out.extend(self.codec.decode(data))
        self.received.extend(out)
        return out

    def of_type(self, kind: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == kind]

    def last(self, kind: str) -> Any | None:
        msgs = self.of_type(kind)
        return msgs[-1] if msgs else None

    def acks(self, command: int) -> list[int]:
        """Results of every COMMAND_ACK received for ``command``."""
        return [m.result for m in self.of_type("COMMAND_ACK") if m.command == command]

    def texts(self) -> list[str]:
        """STATUSTEXT strings, with MAVLink 2 chunks (same non-zero id) joined."""
        out: list[str] = []
        chunks: dict[int, str] = {}
        for m in self.of_type("STATUSTEXT"):
            t = m.text.decode() if isinstance(m.text, bytes) else m.text
            if not getattr(m, "id", 0):
                out.append(t)
                continue
            chunks[m.id] = chunks.get(m.id, "") + t
            if len(t) < 50:
                out.append(chunks.pop(m.id))
        return out
