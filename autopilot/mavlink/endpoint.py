"""MAVLink transport: several links at once, socket I/O in a background thread.

Endpoint strings (pymavlink style):

* ``udpout:HOST:PORT`` send to HOST:PORT from an ephemeral port; replies to that port are read
  (what a GCS listening on 14550 expects, as with PX4/ArduPilot SITL).
* ``udpin:HOST:PORT`` listen; every remote address that sends becomes its own channel (up to
  ``MAX_UDP_PEERS``) and is answered there.
* ``tcpin:HOST:PORT`` a TCP server that accepts **many** clients at once (pymavlink's own
  ``tcpin`` takes one); each client is a channel. Port 0 picks a free port (``bound_address``).
* ``tcp:HOST:PORT`` a TCP client, reconnecting every second while the server is away.

Defaults and the port rule per instance: :mod:`autopilot.ports` (``default_endpoints``; the
launcher uses the same rule); the system id is ``1 + I``. Explicit ``--mavlink`` endpoints are
used as given.

Framing is pymavlink's: every channel owns a parser object used only by the I/O thread and a
packer object used only by the thread that calls :meth:`MavlinkEndpoint.send` (the control
loop): it packs, signs and writes to the socket itself; the I/O thread reads, hands the bytes to
the receive filter (:meth:`~autopilot.mavlink.links.MavlinkLinks._deliver`) and only flushes what
a TCP socket did not take at once (the capped backlog, ``TCP_BACKLOG_MAX_BYTES``; excess counted
and dropped). Nothing here blocks the caller: sockets are non-blocking and received messages
wait in the bounded per-channel queues of :mod:`autopilot.mavlink.links` (``RX_QUEUE_PER_LINK``),
which also holds the receive filter, the round-robin poll, the receive mute and the GCS
heartbeat tracking.

Inbound flood protection: every socket has a receive budget of ``RX_BYTES_PER_S`` bytes per second
(token bucket of ``RX_BURST_BYTES``) and all sockets together ``RX_BYTES_PER_S_TOTAL``; a socket
over budget is not read until its bucket refills (``rx_paused`` counts the pauses). For TCP that
is back-pressure on the sender (nothing lost that was not sent in excess); for UDP the kernel
drops the excess datagrams. This bounds the I/O thread's parsing (pymavlink, ~0.5 us per byte,
holding the GIL the control loop needs) to a few per cent of a core whatever arrives.

MAVLink 2 signing (``autopilot/mavlink/signing.py`` and its parts, ``signing=`` a
:class:`~autopilot.mavlink.signing.VehicleSigning`): with a key active every frame sent is
signed (each channel its own link id, the channel's ``link_id`` modulo 256); every frame
received is checked by the receive filter (:mod:`autopilot.mavlink.links`).
"""

from __future__ import annotations

import errno
import select
import socket
import threading
import time
from typing import Any, Callable

from autopilot.mavlink.links import Channel, MavlinkLinks
#: the receive queue per channel, one of the endpoint's limits (docs/mavlink.md "Limits")
from autopilot.mavlink.links import RX_QUEUE_PER_LINK  # noqa: F401
from autopilot.mavlink.signing import VehicleSigning
from autopilot.ports import parse_endpoint  # noqa: E402

MAX_UDP_PEERS = 16
MAX_TCP_CLIENTS = 32
#: Inbound bytes per socket and second (5.5x a 115200-baud link; a 121-item mission upload is
#: ~7 kB) and its burst; all sockets together at most RX_BYTES_PER_S_TOTAL. At ~0.5 us/byte of
#: parsing that is <= 3 % of a core per socket, <= 13 % in all.
RX_BYTES_PER_S = 64_000
RX_BURST_BYTES = 32_768
RX_BYTES_PER_S_TOTAL = 256_000
#: Bytes read from a TCP socket at once.
RX_CHUNK = 8192
TCP_BACKLOG_MAX_BYTES = 512 * 1024
TCP_RECONNECT_S = 1.0


class MavlinkEndpoint(MavlinkLinks):
    """All MAVLink links of one vehicle: the :class:`~autopilot.mavlink.links.MavlinkLinks` (channels,
    receive filter and queues, poll, mute, GCS tracking) with their sockets and the I/O thread.

    Args:
        urls: endpoint strings (see the module docstring).
        system_id, component_id: our MAVLink identity (component 1 = MAV_COMP_ID_AUTOPILOT1).
        clock: wall clock used for receive timestamps and GCS tracking (injectable for tests).
        signing: the vehicle's MAVLink 2 signing (None: never signs, accepts unsigned).
    """

    def __init__(
        self,
        urls: list[str] | tuple[str, ...],
        system_id: int = 1,
        component_id: int = 1,
        clock: Callable[[], float] = time.monotonic,
        signing: VehicleSigning | None = None,
    ) -> None:
        self.urls = [str(u) for u in urls]
        self.specs = [parse_endpoint(u) for u in self.urls]
        super().__init__(system_id, component_id, clock, signing)
        self._listeners: list[tuple[socket.socket, str]] = []
        self._udp: list[tuple[socket.socket, str, str, tuple[str, int]]] = []  # sock, kind, name, dest/bind
        self._tcp_out: list[dict[str, Any]] = []
        self._rx_budget = _ByteBuckets(RX_BYTES_PER_S, RX_BURST_BYTES)
        self._rx_total = _ByteBuckets(RX_BYTES_PER_S_TOTAL, max(RX_BURST_BYTES, RX_BYTES_PER_S_TOTAL // 4))
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.bound_addresses: dict[str, tuple[str, int]] = {}

    # ---- lifecycle ----------------------------------------------------------------------
    def start(self) -> "MavlinkEndpoint":
        """Open every socket (OSError if a port cannot be bound) and start the I/O thread."""
        try:
            for url, (kind, host, port) in zip(self.urls, self.specs):
                if kind == "udpout":
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    s.setblocking(False)
                    s.bind(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
                    ch = self._add_channel(url, kind, s, addr=(host, port), url=url)
                    self._udp.append((s, kind, url, (host, port)))
                    self.bound_addresses[url] = s.getsockname()
                    del ch
                elif kind == "udpin":
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    s.setblocking(False)
                    s.bind((host, port))
                    self._udp.append((s, kind, url, (host, port)))
                    self.bound_addresses[url] = s.getsockname()
                elif kind == "tcpin":
                    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    s.bind((host, port))
                    s.listen(8)
                    s.setblocking(False)
                    self._listeners.append((s, url))
                    self.bound_addresses[url] = s.getsockname()
                elif kind == "tcp":
                    self._tcp_out.append({"url": url, "addr": (host, port), "chan": None, "next_try": 0.0,
                                          "connecting": None})
        except OSError:
            self.close()
            raise
        self._thread = threading.Thread(target=self._run, name="mavlink-io", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the I/O thread and close every socket (idempotent)."""
        self._stop.set()
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        with self._chan_lock:
            chans = list(self._channels.values())
            self._channels.clear()
        closed: set[int] = set()
        for ch in chans:
            ch.alive = False
            if ch.sock is not None and id(ch.sock) not in closed:
                closed.add(id(ch.sock))
                _close(ch.sock)
        for s, _ in self._listeners:
            _close(s)
        for s, *_ in self._udp:
            _close(s)
        for t in self._tcp_out:
            if t.get("connecting") is not None:
                _close(t["connecting"])
        self._listeners.clear()
        self._udp.clear()
        for s in (self._wake_r, self._wake_w):
            _close(s)

    def __enter__(self) -> "MavlinkEndpoint":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---- public API (caller's thread) ---------------------------------------------------
    def send(self, msg: Any, link_id: int | None = None) -> None:
        """Pack ``msg`` with pymavlink and send it on one channel, or on every channel."""
        if link_id is None:
            targets = self.channels()
        else:
            ch = self.channel(link_id)
            targets = [ch] if ch is not None and ch.alive else []
        signing = self.signing
        for ch in targets:
            try:
                if signing is not None:
                    signing.prepare_packer(ch.packer, ch.link_id)
                buf = msg.pack(ch.packer)
                ch.packer.seq = (ch.packer.seq + 1) % 256
            except Exception:
                self.stats.tx_dropped += 1
                continue
            self._write(ch, bytes(buf))

    def bound_address(self, url: str) -> tuple[str, int]:
        return self.bound_addresses[url]

    # ---- internals ----------------------------------------------------------------------
    def _drop_channel(self, ch: Channel) -> None:
        self._forget_channel(ch)
        if ch.kind in ("tcpin", "tcp") and ch.sock is not None:
            self._rx_budget.forget(id(ch.sock))
            _close(ch.sock)
            self.stats.tcp_closed += 1

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _write(self, ch: Channel, buf: bytes) -> None:
        if ch.sock is None:
            return
        if ch.kind in ("udpout", "udpin"):
            try:
                ch.sock.sendto(buf, ch.addr)
                self.stats.tx_messages += 1
            except OSError:
                self.stats.tx_dropped += 1
            return
        with ch.lock:
            if ch.outbuf:
                if len(ch.outbuf) + len(buf) > TCP_BACKLOG_MAX_BYTES:
                    self.stats.tx_dropped += 1
                    return
                ch.outbuf.extend(buf)
                self.stats.tx_messages += 1
                return
            try:
                n = ch.sock.send(buf)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                self.stats.tx_dropped += 1
                ch.alive = False
                self._wake()
                return
            self.stats.tx_messages += 1
            if n < len(buf):
                ch.outbuf.extend(buf[n:])
                self._wake()

    def _udp_channel_for(self, sock: socket.socket, kind: str, name: str, addr: tuple[str, int]) -> Channel | None:
        with self._chan_lock:
            for ch in self._channels.values():
                if ch.sock is sock and (kind == "udpout" or ch.addr == addr):
                    return ch
            peers = sum(1 for c in self._channels.values() if c.sock is sock)
        if kind == "udpout":
            return None
        if peers >= MAX_UDP_PEERS:
            return None
        return self._add_channel(f"{name}#{addr[0]}:{addr[1]}", kind, sock, addr=addr, url=name)

    def _service_tcp_out(self, now: float) -> None:
        for t in self._tcp_out:
            ch = t["chan"]
            if ch is not None and ch.alive:
                continue
            if ch is not None and not ch.alive:
                self._drop_channel(ch)
                t["chan"] = None
                t["next_try"] = now + TCP_RECONNECT_S
            if t["connecting"] is None and now >= t["next_try"]:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setblocking(False)
                err = s.connect_ex(t["addr"])
                if err in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
                    t["connecting"] = s
                    t["since"] = now
                else:
                    _close(s)
                    t["next_try"] = now + TCP_RECONNECT_S
            elif t["connecting"] is not None:
                s = t["connecting"]
                err = s.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
                try:
                    s.getpeername()
                    connected = True
                except OSError:
                    connected = False
                if connected and err == 0:
                    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    t["chan"] = self._add_channel(t["url"], "tcp", s, addr=t["addr"], url=t["url"])
                    t["connecting"] = None
                elif err != 0 or now - t["since"] > 3.0:
                    _close(s)
                    t["connecting"] = None
                    t["next_try"] = now + TCP_RECONNECT_S

    def _run(self) -> None:
        buf_size = 65536
        while not self._stop.is_set():
            now = self.clock()
            if self._tcp_out:
                self._service_tcp_out(now)
            tcp_chans = [c for c in self.channels() if c.kind in ("tcpin", "tcp")]
            for c in list(tcp_chans):
                if not c.alive:
                    self._drop_channel(c)
                    tcp_chans.remove(c)
            rlist: list[Any] = [self._wake_r]
            rlist += [s for s, _ in self._listeners]
            paused = 0
            if self._rx_total.tokens(0, now) > 0:
                for s in [s for s, *_ in self._udp] + [c.sock for c in tcp_chans]:
                    if self._rx_budget.tokens(id(s), now) > 0:
                        rlist.append(s)
                    else:
                        paused += 1
            else:
                paused = 1
            if paused:
                self.stats.rx_paused += paused
            wlist = [c.sock for c in tcp_chans if c.outbuf]
            wlist += [t["connecting"] for t in self._tcp_out if t.get("connecting") is not None]
            try:
                readable, writable, _ = select.select(rlist, wlist, [], 0.01 if paused else 0.05)
            except (OSError, ValueError):
                # A socket closed under us: rebuild the lists on the next round.
                time.sleep(0.005)
                continue
            now = self.clock()
            for s in readable:
                if s is self._wake_r:
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except OSError:
                        pass
                    continue
                listener = next((url for ls, url in self._listeners if ls is s), None)
                if listener is not None:
                    self._accept(s, listener)
                    continue
                udp = next((u for u in self._udp if u[0] is s), None)
                if udp is not None:
                    self._read_udp(udp, now, buf_size)
                    continue
                ch = next((c for c in tcp_chans if c.sock is s), None)
                if ch is not None:
                    try:
                        data = s.recv(RX_CHUNK)
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        data = b""
                    if not data:
                        self._drop_channel(ch)
                        continue
                    self._charge_rx(s, len(data), now)
                    self._deliver(ch, data, now)
            for s in writable:
                ch = next((c for c in tcp_chans if c.sock is s), None)
                if ch is None:
                    continue
                with ch.lock:
                    try:
                        n = s.send(ch.outbuf)
                        del ch.outbuf[:n]
                    except (BlockingIOError, InterruptedError):
                        pass
                    except OSError:
                        ch.outbuf.clear()
                        ch.alive = False

    def _charge_rx(self, sock: socket.socket, n: int, now: float) -> None:
        self._rx_budget.charge(id(sock), n, now)
        self._rx_total.charge(0, n, now)

    def _accept(self, listener: socket.socket, url: str) -> None:
        for _ in range(8):
            try:
                conn, addr = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            open_clients = sum(1 for c in self.channels() if c.kind == "tcpin")
            if open_clients >= MAX_TCP_CLIENTS:
                _close(conn)
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.stats.tcp_accepted += 1
            self._add_channel(f"{url}#{addr[0]}:{addr[1]}", "tcpin", conn, addr=addr, url=url)

    def _read_udp(self, udp: tuple[socket.socket, str, str, tuple[str, int]], now: float, buf_size: int) -> None:
        s, kind, name, _ = udp
        for _ in range(64):
            if self._rx_budget.tokens(id(s), now) <= 0 or self._rx_total.tokens(0, now) <= 0:
                return  # over budget: the rest waits in (or overflows) the kernel buffer
            try:
                data, addr = s.recvfrom(buf_size)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on the socket
            self._charge_rx(s, len(data), now)
            ch = self._udp_channel_for(s, kind, name, addr)
            if ch is None:
                self.stats.rx_bytes += len(data)
                continue
            self._deliver(ch, data, now)


class _ByteBuckets:
    """Token buckets of bytes keyed by an int, refilled at ``rate`` bytes/s up to ``burst``;
    used only by the I/O thread."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = float(rate)
        self.burst = float(burst)
        self._b: dict[int, list[float]] = {}

    def tokens(self, key: int, now: float) -> float:
        b = self._b.get(key)
        if b is None:
            b = self._b[key] = [self.burst, now]
        elif now > b[1]:
            b[0] = min(self.burst, b[0] + (now - b[1]) * self.rate)
            b[1] = now
        return b[0]

    def charge(self, key: int, n: int, now: float) -> None:
        self.tokens(key, now)
        b = self._b[key]
        b[0] = max(-self.burst, b[0] - n)

    def forget(self, key: int) -> None:
        self._b.pop(key, None)


def _close(s: socket.socket) -> None:
    try:
        s.close()
    except OSError:
        pass
