"""Conformance plant: an independent quadrotor plant written from ``docs/plant-link.md`` alone.

It keeps the page honest. Nothing here comes from ``sitl`` or ``autopilot``: the messages are
packed and unpacked with :mod:`struct` from the page's byte tables, zenoh is used directly, and
the vehicle is its own model built from the page's "The vehicle a plant must simulate":

- "+" rotor layout (1 front, 2 left, 3 rear, 4 right; 1 and 3 spin about -z), the Eq. 4 mixer
  with the arm length in U2 and U3, the rotors' angular momentum h = -J Omega_r e3;
- rigid body in world ENU / body FLU: position, velocity, unit quaternion (w, x, y, z, body to
  world), body rates, and the four rotor speeds as a first-order lag (tau = 0.02 s) -- all 17
  states integrated together by one classical RK4 at 1 kHz (the reference plant integrates the
  lag exactly instead; the page leaves the method open);
- the page's ground plane (resting, lift-off, touchdown);
- sensors: instantaneous IMU at the end of every 4 ms frame, position and heading in every 5th
  frame (50 Hz) with t_us = the frame time, no baro; white noise of the sizes in
  ``config/sensors.toml`` (seeded), no biases.

It speaks the link in unpaced lockstep: frame 0 at start, one frame per accepted answer,
re-sends every ``--resend-s`` while unanswered, HELLO / RESET, CLOCK at start, at 1 Hz, on HELLO
and reset and at stop, TRUTH after every new frame. Its own state goes to ``--state-log`` (CSV,
one row per frame) so a test can check where the vehicle really is.

Run by hand::

    python tests/conformance/plant.py --listen tcp/127.0.0.1:7447 --state-log /tmp/state.csv
    python -m autopilot --scenario ground-start
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import secrets
import signal
import struct
import sys
import threading
import time

import numpy as np

# ---- the page's encoding -----------------------------------------------------------------------

MAGIC = b"QPLK"
VERSION = 2
T_SENSORS, T_COMMAND, T_TRUTH, T_CLOCK = 1, 2, 3, 4
HEADER_FMT = "<4sBBHHHI"  # magic, version, msg_type, instance, size, reserved, epoch
SENSORS = struct.Struct(HEADER_FMT + "QqII" + "q3d3d" + "q3d" + "qd" + "qd")
COMMAND = struct.Struct(HEADER_FMT + "IIQq4d")
TRUTH = struct.Struct(HEADER_FMT + "QqII" + "3d3d4d3d3d3d4d3d3d")
CLOCK = struct.Struct(HEADER_FMT + "QqIBBHdIf7Q")
SIZES = {T_SENSORS: 160, T_COMMAND: 72, T_TRUTH: 272, T_CLOCK: 112}
assert (SENSORS.size, COMMAND.size, TRUTH.size, CLOCK.size) == (160, 72, 272, 112)
HELLO, RESET = 0x1, 0x2
HAS_POSITION, HAS_HEADING = 0x1, 0x2
MODE_LOCKSTEP = 0
STATE_STARTING, STATE_RUNNING, STATE_STOPPING = 0, 1, 2


class Malformed(ValueError):
    pass


def parse_command(data: bytes, instance: int) -> tuple[int, int, int, int, int, tuple[float, ...]]:
    """Validate a COMMAND in the page's order; (sender epoch, plant_epoch, flags, frame, t_us, omega)."""
    if len(data) < 16:
        raise Malformed(f"{len(data)} bytes: shorter than the header")
    magic, version, mtype, inst, size, _res, epoch = struct.unpack_from(HEADER_FMT, data)
    if magic != MAGIC:
        raise Malformed(f"bad magic {magic!r}")
    if version != VERSION:
        raise Malformed(f"protocol version {version}, this side speaks version {VERSION}")
    if mtype not in SIZES or mtype != T_COMMAND:
        raise Malformed(f"message type {mtype} on the command key")
    if size != SIZES[T_COMMAND] or len(data) != SIZES[T_COMMAND]:
        raise Malformed(f"size field {size}, length {len(data)}, expected {SIZES[T_COMMAND]}")
    if inst != instance:
        raise Malformed(f"instance {inst}, this plant is instance {instance}")
    v = COMMAND.unpack(data)
    plant_epoch, flags, frame, t_us = v[7], v[8], v[9], v[10]
    omega = v[11:15]
    if not all(math.isfinite(x) for x in omega):
        raise Malformed("non-finite rotor speed")
    return epoch, plant_epoch, flags, frame, t_us, omega


# ---- the page's vehicle --------------------------------------------------------------------------

M, G = 0.65, 9.81
L, B, D = 0.23, 3.1e-5, 7.5e-7
IXX, IYY, IZZ, JR = 7.5e-3, 7.5e-3, 1.3e-2, 6.0e-5
TAU = 0.02
OMEGA_MAX = math.sqrt(125.0 / (4.0 * B))
FRAME_US = 4000
STEPS = 4                      # RK4 steps per frame: 1 kHz
H = FRAME_US * 1e-6 / STEPS
SLOW_EVERY = 5                 # position and heading: every 5th frame (50 Hz)
NOISE = {"gyro": 0.003, "accel": 0.03, "pos": 0.02, "head": 0.02}


def mixer(om):
    """Eq. 4 of the page: rotor speeds -> (U1, U2, U3, U4) and Omega_r."""
    w1, w2, w3, w4 = (o * o for o in om)
    return (B * (w1 + w2 + w3 + w4), B * L * (w2 - w4), B * L * (w3 - w1), D * (w1 - w2 + w3 - w4),
            om[0] - om[1] + om[2] - om[3])


def rot(qw, qx, qy, qz):
    """Body -> world rotation matrix of a unit quaternion (rows)."""
    return ((1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
            (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
            (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)))


def deriv(s, cmd):
    """d/dt of the 17 states: p(3) v(3) q(4) w(3) Omega(4)."""
    qw, qx, qy, qz = s[6:10]
    p, q, r = s[10:13]
    om = s[13:17]
    u1, u2, u3, u4, o_r = mixer(om)
    R = rot(qw, qx, qy, qz)
    acc = (R[0][2] * u1 / M, R[1][2] * u1 / M, R[2][2] * u1 / M - G)      # m dv/dt = R e3 U1 - m g e3
    dq = (0.5 * (-qx * p - qy * q - qz * r), 0.5 * (qw * p + qy * r - qz * q),  # 1/2 q * (0, w)
          0.5 * (qw * q + qz * p - qx * r), 0.5 * (qw * r + qx * q - qy * p))
    hz = -JR * o_r                                                        # h = (0, 0, -J Omega_r)
    iw = (IXX * p, IYY * q, IZZ * r)
    wxiw = (q * iw[2] - r * iw[1], r * iw[0] - p * iw[2], p * iw[1] - q * iw[0])
    wxh = (q * hz, -p * hz, 0.0)
    dw = ((-wxiw[0] - wxh[0] + u2) / IXX, (-wxiw[1] - wxh[1] + u3) / IYY, (-wxiw[2] - wxh[2] + u4) / IZZ)
    dom = tuple((c - o) / TAU for c, o in zip(cmd, om))
    return (s[3], s[4], s[5]) + acc + dq + dw + dom


def yaw_of(qw, qx, qy, qz) -> float:
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def euler_of(s):
    qw, qx, qy, qz = s[6:10]
    phi = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    theta = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
    return phi, theta, yaw_of(qw, qx, qy, qz)


def wrap(a: float) -> float:
    """To (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


class Vehicle:
    """The page's rigid body with rotor lag and ground plane (starts resting at the origin)."""

    def __init__(self, seed: int, noise: bool) -> None:
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.s = (0.0,) * 6 + (1.0, 0.0, 0.0, 0.0) + (0.0,) * 7
        self.on_ground = True

    def _rest(self, s):
        psi = yaw_of(*s[6:10])
        return (s[0], s[1], 0.0, 0.0, 0.0, 0.0, math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2), 0.0, 0.0, 0.0) + s[13:17]

    def step_frame(self, cmd) -> None:
        cmd = tuple(min(max(c, 0.0), OMEGA_MAX) for c in cmd)
        for _ in range(STEPS):
            s = self.s
            if self.on_ground:
                if mixer(s[13:17])[0] <= M * G:    # resting: only the rotors move
                    e = math.exp(-H / TAU)
                    self.s = s[:13] + tuple(c + (o - c) * e for c, o in zip(cmd, s[13:17]))
                    continue
                self.on_ground = False             # lift-off: this step in flight
            k1 = deriv(s, cmd)
            k2 = deriv(tuple(a + 0.5 * H * b for a, b in zip(s, k1)), cmd)
            k3 = deriv(tuple(a + 0.5 * H * b for a, b in zip(s, k2)), cmd)
            k4 = deriv(tuple(a + H * b for a, b in zip(s, k3)), cmd)
            s = tuple(a + H / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
            n = math.sqrt(sum(x * x for x in s[6:10]))
            s = s[:6] + tuple(x / n for x in s[6:10]) + s[10:]
            if s[2] < 0.0:                         # touchdown
                s = self._rest(s)
                self.on_ground = True
            self.s = s

    def specific_force(self):
        """R^T (a - g_world) now, body FLU."""
        s = self.s
        R = rot(*s[6:10])
        if self.on_ground:
            a = (0.0, 0.0, 0.0)
        else:
            a = deriv(s, s[13:17])[3:6]
        f = (a[0], a[1], a[2] + G)
        return tuple(R[0][i] * f[0] + R[1][i] * f[1] + R[2][i] * f[2] for i in range(3))

    def _n(self, sigma: float, n: int):
        if not self.noise:
            return (0.0,) * n
        return tuple((sigma * self.rng.standard_normal(n)).tolist())

    def sensors(self, frame: int):
        """(present, gyro, accel, pos, psi) of the frame just completed."""
        s = self.s
        gyro = tuple(a + b for a, b in zip(s[10:13], self._n(NOISE["gyro"], 3)))
        accel = tuple(a + b for a, b in zip(self.specific_force(), self._n(NOISE["accel"], 3)))
        if frame % SLOW_EVERY:
            return 0, gyro, accel, (0.0, 0.0, 0.0), 0.0
        pos = tuple(a + b for a, b in zip(s[0:3], self._n(NOISE["pos"], 3)))
        psi = wrap(yaw_of(*s[6:10]) + self._n(NOISE["head"], 1)[0])
        return HAS_POSITION | HAS_HEADING, gyro, accel, pos, psi


# ---- the page's lockstep -------------------------------------------------------------------------


def new_epoch(old: int = 0) -> int:
    while True:
        e = secrets.randbits(32)
        if e and e != old:
            return e


class ConformancePlant:
    def __init__(self, args) -> None:
        self.args = args
        self.instance = args.instance
        self.keys = {k: f"{args.prefix}/{args.instance}/{k}" for k in ("sensors", "command", "truth", "clock")}
        self.inbox: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.counts = {"accepted": 0, "ignored": 0, "malformed": 0, "resends": 0, "restarts": 0, "hellos": 0}
        self.peer_epoch = 0
        self.log = open(args.state_log, "w", buffering=1) if args.state_log else None
        if self.log:
            self.log.write("frame,t_s,x,y,z,vx,vy,vz,phi,theta,psi,p,q,r,om1,om2,om3,om4,on_ground\n")
        self._new_session()

    def _new_session(self) -> None:
        self.epoch = new_epoch(getattr(self, "epoch", 0))
        self.vehicle = Vehicle(self.args.seed, not self.args.no_noise)
        self.frame = 0
        self.state = STATE_STARTING
        self.sensor_bytes = b""
        self.t_wall0 = time.monotonic()
        self.t_sim0 = 0
        self.achieved = 0.0

    def t_us(self) -> int:
        return self.frame * FRAME_US

    # -- messages --
    def _header(self, mtype: int):
        return (MAGIC, VERSION, mtype, self.instance, SIZES[mtype], 0, self.epoch)

    def publish_frame(self) -> None:
        present, gyro, accel, pos, psi = self.vehicle.sensors(self.frame)
        t = self.t_us()
        pt = t if present & HAS_POSITION else 0
        ht = t if present & HAS_HEADING else 0
        self.sensor_bytes = SENSORS.pack(*self._header(T_SENSORS), self.frame, t, present, 0, t, *gyro, *accel,
                                         pt, *pos, ht, psi, 0, 0.0)
        self.pubs["sensors"].put(self.sensor_bytes)
        v = self.vehicle
        s = v.s
        phi, theta, psi_true = euler_of(s)
        p, q, r = s[10:13]
        sf, cf, ct = math.sin(phi), math.cos(phi), math.cos(theta)
        euler_rates = (p + (q * sf + r * cf) * math.tan(theta), q * cf - r * sf, (q * sf + r * cf) / ct)
        self.pubs["truth"].put(TRUTH.pack(*self._header(T_TRUTH), self.frame, t, 1 if v.on_ground else 0, 0,
                                          *s[0:6], *s[6:10], phi, theta, psi_true, *s[10:13], *euler_rates,
                                          *s[13:17], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        self.last_pub = time.monotonic()
        if self.log:
            self.log.write(f"{self.frame},{t * 1e-6:.6f}," + ",".join(f"{x:.6g}" for x in (*s[0:6], phi, theta, psi_true,
                                                                                        *s[10:17]))
                           + f",{int(v.on_ground)}\n")

    def publish_clock(self, state: int | None = None) -> None:
        c = self.counts
        self.pubs["clock"].put(CLOCK.pack(*self._header(T_CLOCK), self.frame, self.t_us(), FRAME_US, MODE_LOCKSTEP,
                                          self.state if state is None else state, 0, 0.0, self.peer_epoch,
                                          self.achieved, c["accepted"], c["ignored"], c["malformed"],
                                          c["resends"], 0, c["restarts"], 0))
        self.last_clock = time.monotonic()

    # -- commands --
    def handle(self, data: bytes) -> None:
        try:
            epoch, plant_epoch, flags, frame, _t_us, omega = parse_command(data, self.instance)
        except Malformed as exc:
            self.counts["malformed"] += 1
            print(f"conformance plant: dropped malformed command: {exc}", file=sys.stderr, flush=True)
            return
        if flags & RESET:
            if plant_epoch != self.epoch:
                self.counts["ignored"] += 1
                return
            self.peer_epoch = epoch
            self.counts["restarts"] += 1
            self._new_session()
            print(f"conformance plant: reset, epoch {self.epoch:08x}", file=sys.stderr, flush=True)
            self.publish_frame()
            self.publish_clock()
            return
        if flags & HELLO:
            self.counts["hellos"] += 1
            self.peer_epoch = epoch
            self.pubs["sensors"].put(self.sensor_bytes)
            self.publish_clock()
            return
        if plant_epoch != self.epoch or frame != self.frame:
            self.counts["ignored"] += 1
            return
        if epoch != self.peer_epoch:
            print(f"conformance plant: autopilot epoch {epoch:08x}", file=sys.stderr, flush=True)
            self.peer_epoch = epoch
        self.counts["accepted"] += 1
        self.state = STATE_RUNNING
        self.vehicle.step_frame(omega)
        self.frame += 1
        self.publish_frame()

    # -- main loop --
    def run(self) -> int:
        import zenoh

        cfg = {"mode": "peer", "listen": {"endpoints": [self.args.listen]}, "connect": {"endpoints": []},
               "scouting": {"multicast": {"enabled": False}}}
        if not self.args.no_low_latency:
            cfg["transport"] = {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
        try:
            self.pubs = {k: session.declare_publisher(self.keys[k], congestion_control=zenoh.CongestionControl.BLOCK,
                                                      express=True) for k in ("sensors", "truth", "clock")}
            sub = session.declare_subscriber(self.keys["command"], lambda s: self.inbox.put(s.payload.to_bytes()))
            print(f"conformance plant: epoch {self.epoch:08x} listening on {self.args.listen}, keys "
                  f"{self.keys['sensors']} ...", file=sys.stderr, flush=True)
            self.publish_frame()
            self.publish_clock()
            duration_us = None if self.args.duration is None else int(self.args.duration * 1e6)
            while not self.stop.is_set():
                now = time.monotonic()
                if now - self.last_clock >= 1.0:
                    dt = now - self.t_wall0
                    self.achieved = (self.t_us() - self.t_sim0) * 1e-6 / dt if dt > 0 else 0.0
                    self.t_wall0, self.t_sim0 = now, self.t_us()
                    self.publish_clock()
                    if self.log:
                        self.log.flush()
                if now - self.last_pub >= self.args.resend_s:
                    self.counts["resends"] += 1
                    self.pubs["sensors"].put(self.sensor_bytes)
                    self.last_pub = now
                wait = max(0.0, min(self.last_pub + self.args.resend_s, self.last_clock + 1.0) - now)
                try:
                    data = self.inbox.get(timeout=min(wait, 0.1))
                except queue.Empty:
                    continue
                self.handle(data)
                if duration_us is not None and self.t_us() >= duration_us:
                    break
            self.publish_clock(STATE_STOPPING)
            sub.undeclare()
        finally:
            session.close()
            if self.log:
                self.log.close()
        print(f"conformance plant: stopped at frame {self.frame}; " + " ".join(f"{k}={v}" for k, v in self.counts.items()),
              file=sys.stderr, flush=True)
        return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", default="tcp/127.0.0.1:7447", help="zenoh endpoint to listen on")
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--prefix", default="quad", help="key prefix")
    p.add_argument("--resend-s", type=float, default=0.2, help="lockstep re-send interval (wall clock)")
    p.add_argument("--state-log", default=None, help="CSV of the plant's own state, one row per frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-noise", action="store_true", help="ideal sensors")
    p.add_argument("--no-low-latency", action="store_true", help="zenoh's default transport")
    p.add_argument("--duration", type=float, default=None, help="stop after this much simulated time (s)")
    args = p.parse_args(argv)
    plant = ConformancePlant(args)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: plant.stop.set())
    return plant.run()


if __name__ == "__main__":
    sys.exit(main())
