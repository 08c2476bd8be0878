"""The parameter protocol client (mavlink.io "Parameter Protocol"): ``vehicle.params``.

List (PARAM_REQUEST_LIST, re-requesting missing indices), read (PARAM_REQUEST_READ by name) and
write (PARAM_SET, checked against the PARAM_VALUE echo). Values travel as float32 (C-cast, as
ArduPilot and REAL32 parameters do).
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from gcs_tools.errors import ParamError, WaitTimeout

if TYPE_CHECKING:
    from gcs_tools.link import Link


def float32_equal(a: float, b: float) -> bool:
    """Equal as MAVLink carries parameter values (float32), to 1e-6 relative."""
    fa = struct.unpack("<f", struct.pack("<f", a))[0]
    fb = struct.unpack("<f", struct.pack("<f", b))[0]
    return fa == fb or abs(fa - fb) <= 1e-6 * max(1.0, abs(fb))


class ParamClient:
    """The parameter protocol over a :class:`~gcs_tools.link.Link` (``vehicle.params``)."""

    def __init__(self, link: "Link") -> None:
        self.link = link

    def list(self, timeout_s: float = 10.0, quiet_s: float = 1.0) -> dict[str, tuple[float, int]]:
        """All parameters: name -> (value, MAV_PARAM_TYPE). Re-requests missing indices."""
        params: dict[str, tuple[float, int]] = {}
        seen: set[int] = set()
        total: int | None = None
        self.link.conn.mav.param_request_list_send(self.link.target_system, self.link.target_component)
        end = self.link.clock() + timeout_s
        last_rx = self.link.clock()
        while self.link.clock() < end:
            m = self.link.recv(0.1)
            if m is not None and m.get_type() == "PARAM_VALUE" and self.link._from_target(m):
                params[m.param_id] = (float(m.param_value), int(m.param_type))
                total = int(m.param_count)
                if 0 <= m.param_index < 65535:
                    seen.add(int(m.param_index))
                last_rx = self.link.clock()
                if total is not None and len(seen) >= total:
                    return params
            elif self.link.clock() - last_rx > quiet_s:
                if total is None:
                    self.link.conn.mav.param_request_list_send(self.link.target_system, self.link.target_component)
                else:
                    for i in sorted(set(range(total)) - seen)[:10]:
                        self.link.conn.mav.param_request_read_send(self.link.target_system,
                                                              self.link.target_component, b"", i)
                last_rx = self.link.clock()
        got = len(seen)
        raise ParamError(f"parameter list incomplete after {timeout_s:g} s: {got} of "
                         f"{total if total is not None else '?'} received")

    def get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> tuple[float, int]:
        """Read one parameter: (value, MAV_PARAM_TYPE). Raises :class:`ParamError`."""
        for _ in range(retries + 1):
            self.link.conn.mav.param_request_read_send(self.link.target_system, self.link.target_component,
                                                  name.encode(), -1)
            try:
                m = self.link.wait_message("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
                return float(m.param_value), int(m.param_type)
            except WaitTimeout:
                continue
        raise ParamError(f"parameter {name}: no PARAM_VALUE after {retries + 1} requests (unknown name?)")

    def set(self, name: str, value: float, param_type: int | None = None,
                  timeout_s: float = 1.0, retries: int = 3) -> float:
        """Set a parameter and check the PARAM_VALUE echo; returns the echoed value.

        ``param_type`` defaults to the type the vehicle reports (read first). Values travel as
        a float (C-cast, as ArduPilot and REAL32 parameters do). Raises :class:`ParamError`
        if no echo comes or the echoed value differs (rejected or clamped).
        """
        if len(name) > 16:
            raise ParamError(f"parameter id {name!r} is longer than 16 characters")
        if param_type is None:
            _, param_type = self.get(name)
        for _ in range(retries + 1):
            self.link.conn.mav.param_set_send(self.link.target_system, self.link.target_component, name.encode(),
                                         float(value), param_type)
            try:
                m = self.link.wait_message("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
            except WaitTimeout:
                continue
            echoed = float(m.param_value)
            if not float32_equal(echoed, float(value)):
                raise ParamError(f"parameter {name}: set {value!r} but the vehicle reports {echoed!r}")
            return echoed
        raise ParamError(f"parameter {name}: no PARAM_VALUE echo after {retries + 1} PARAM_SETs")
