"""A fleet of SITL vehicles: who is who, where their homes are, which ports and keys they use.

Pure logic for ``sim-vehicle --count N`` (docs/fleet.md); no I/O, no processes. Vehicle ``k``
(``k = 0 .. N-1``) of a fleet started at base instance ``B`` is instance ``I = B + k``:

=================  ============================================================================
system id          ``1 + I``
MAVLink            the autopilot's default endpoints of instance ``I`` (GCS and TCP ports ``+10 I``, API port ``+I``), or the
                   ``--mavlink`` endpoints given for the fleet with their ports shifted ``+10 k``
zenoh              the plant listens on ``tcp/<link.listen_host>:<link.base_port + I>``, keys
                   ``<link.key_prefix>/<I>/...``
seed               ``seed + k`` (every vehicle its own noise and turbulence)
home               the base home moved ``k * DIST`` metres along ``BEARING`` (``--auto-offset-line
                   BEARING,DIST``, as ArduPilot's ``sim_vehicle.py``); the base home is the
                   configuration's ``[home]`` (with ``--set home.*``)
logs               ``DIR/vehicle-<I>/`` (a single vehicle keeps ``DIR`` itself)
=================  ============================================================================

A fleet file (``sim-vehicle --fleet FILE``, e.g. ``config/fleets/square.toml``) lists the
vehicles instead: one ``[[vehicle]]`` table each, in order, with the home offset ``east_m`` /
``north_m`` (m from the base home, default 0) and ``set``, a list of ``--set`` items for that
vehicle only (its scenario values, weather, failures; applied after the command line's). See
:func:`parse_fleet_file`.

Homes: the offset is a local east/north displacement from the base home (bearing in degrees
clockwise from true north, distance in metres), mapped to latitude/longitude with the autopilot's
own home geodesy (:class:`autopilot.geodesy.HomeGeodesy`), so vehicle ``k``'s home
is exactly at ENU ``(k d sin b, k d cos b, 0)`` in vehicle 0's frame. All homes share the base
altitude (the simulated ground is flat).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.config_loader import ConfigError
from autopilot.geodesy import GeoPoint, HomeGeodesy
from autopilot.plant_link.schema import link_keys
from autopilot.ports import default_endpoints, parse_endpoint

#: Explicit ``--mavlink`` endpoints of a fleet: vehicle k adds 10 * k to each port (ArduPilot's
#: per-instance step; the defaults follow ``autopilot.ports.default_endpoints``).
MAVLINK_PORT_STEP = 10
#: Instances the processes accept (``sitl --instance`` range).
MAX_INSTANCE = 1000
#: Default spacing of ``--count N`` homes: a line to the east, 5 m apart (helices of 1 m radius
#: flown around each home never come closer than 3 m).
DEFAULT_OFFSET_LINE = "90,5"


@dataclass(frozen=True, slots=True)
class OffsetLine:
    """Homes along a line: vehicle ``k`` at ``k * distance_m`` metres towards ``bearing_deg``
    (deg clockwise from true north)."""

    bearing_deg: float
    distance_m: float

    def offset_enu_m(self, k: int) -> tuple[float, float]:
        """(east, north) offset (m) of vehicle ``k`` from the base home."""
        b = math.radians(self.bearing_deg)
        d = k * self.distance_m
        return d * math.sin(b), d * math.cos(b)


def parse_offset_line(text: str) -> OffsetLine:
    """``"BEARING_DEG,DIST_M"`` -> :class:`OffsetLine`; ValueError naming the problem.

    The distance must be finite and >= 0 (0: every vehicle at the base home).
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise ValueError(f"offset line must be BEARING_DEG,DIST_M, got {text!r}")
    try:
        bearing, dist = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"offset line must be two numbers BEARING_DEG,DIST_M, got {text!r}") from None
    if not (math.isfinite(bearing) and math.isfinite(dist)):
        raise ValueError(f"offset line values must be finite, got {text!r}")
    if dist < 0.0:
        raise ValueError(f"offset line distance must be >= 0 m, got {dist:g}")
    return OffsetLine(bearing % 360.0, dist)


@dataclass(frozen=True, slots=True)
class FleetFileVehicle:
    """One ``[[vehicle]]`` of a fleet file: home offset (m east, m north of the base home) and
    ``--set`` items for this vehicle only."""

    east_m: float = 0.0
    north_m: float = 0.0
    overrides: tuple[str, ...] = ()


_VEHICLE_KEYS = ("east_m", "north_m", "set")


def parse_fleet_file(data: dict, source: str) -> list[FleetFileVehicle]:
    """The vehicles of a parsed fleet file (TOML as a dict); ConfigError naming ``source`` and the key.

    Layout::

        [[vehicle]]          # vehicle 0 (instance --instance)
        east_m = 0.0         # m, home offset from the configured home (default 0)
        north_m = 0.0        # m
        set = ["atmosphere.wind.speed_m_s=3"]   # --set items for this vehicle only (default none)
        [[vehicle]]          # vehicle 1 ...
    """
    unknown = sorted(set(data) - {"vehicle"})
    if unknown:
        raise ConfigError(f"{source}: unknown key {unknown[0]!r} (a fleet file has only [[vehicle]] tables)")
    tables = data.get("vehicle")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{source}: needs at least one [[vehicle]] table")
    out = []
    for i, t in enumerate(tables):
        where = f"{source}: vehicle[{i}]"
        bad = sorted(set(t) - set(_VEHICLE_KEYS))
        if bad:
            raise ConfigError(f"{where}: unknown key {bad[0]!r}; allowed: {', '.join(_VEHICLE_KEYS)}")
        offs = []
        for key in ("east_m", "north_m"):
            v = t.get(key, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) \
                    or abs(float(v)) > 100_000.0:
                raise ConfigError(f"{where}.{key}: must be a number of metres within +-100 km, got {v!r}")
            offs.append(float(v))
        items = t.get("set", [])
        if not isinstance(items, list) or not all(isinstance(x, str) and "=" in x for x in items):
            raise ConfigError(f"{where}.set: must be a list of \"section.key=value\" strings, got {items!r}")
        out.append(FleetFileVehicle(offs[0], offs[1], tuple(items)))
    return out


def homes_at_offsets(base: GeoPoint, offsets_en_m: list[tuple[float, float]]) -> list[GeoPoint]:
    """Homes ``(east, north)`` metres from ``base`` (vehicle 0's frame), at the base altitude."""
    if not offsets_en_m:
        raise ValueError("no vehicles")
    if len(offsets_en_m) == 1 and offsets_en_m[0] == (0.0, 0.0):
        return [GeoPoint(base.lat_deg, base.lon_deg, base.alt_amsl_m)]
    geodesy = HomeGeodesy(base.lat_deg, base.lon_deg, base.alt_amsl_m)
    homes = []
    for e, n in offsets_en_m:
        if e == 0.0 and n == 0.0:
            homes.append(GeoPoint(base.lat_deg, base.lon_deg, base.alt_amsl_m))
            continue
        g = geodesy.enu_to_global([e, n, 0.0])
        homes.append(GeoPoint(g.lat_deg, g.lon_deg, base.alt_amsl_m))
    return homes


def fleet_homes(base: GeoPoint, count: int, line: OffsetLine) -> list[GeoPoint]:
    """Homes of a ``count``-vehicle fleet: vehicle 0 at ``base``, vehicle k ``k`` steps along ``line``.

    ``base``: WGS-84 latitude/longitude (deg) and altitude AMSL (m). Raises ValueError for a
    count below 1 or, with more than one vehicle, a base the local frame cannot be built around
    (pole, out of range).
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if count == 1:  # one vehicle: the base home as configured, nothing to compute (or to refuse)
        return [GeoPoint(base.lat_deg, base.lon_deg, base.alt_amsl_m)]
    geodesy = HomeGeodesy(base.lat_deg, base.lon_deg, base.alt_amsl_m)
    homes = [GeoPoint(base.lat_deg, base.lon_deg, base.alt_amsl_m)]
    for k in range(1, count):
        e, n = line.offset_enu_m(k)
        g = geodesy.enu_to_global([e, n, 0.0])
        homes.append(GeoPoint(g.lat_deg, g.lon_deg, base.alt_amsl_m))
    return homes


def shift_endpoint(url: str, k: int) -> str:
    """MAVLink endpoint ``url`` with its port moved by ``10 * k`` (ValueError if malformed or > 65535)."""
    kind, host, port = parse_endpoint(url)
    new = port + MAVLINK_PORT_STEP * k
    if new > 65535:
        raise ValueError(f"MAVLink endpoint {url!r} shifted for vehicle {k} needs port {new} > 65535")
    return f"{kind}:{host}:{new}"


def default_mavlink_endpoints(instance: int) -> list[str]:
    """The autopilot's default MAVLink endpoints for ``instance`` (the autopilot owns the rule:
    :func:`autopilot.ports.default_endpoints`; docs/mavlink.md "Connecting")."""
    return default_endpoints(instance)


def gcs_hint(endpoint: str) -> str:
    """How a ground station connects to the autopilot endpoint ``endpoint`` (pymavlink string)."""
    kind, _, rest = endpoint.partition(":")
    return {"udpout": f"udp:{rest} (listen)", "tcpin": f"tcp:{rest}", "udpin": f"udpout:{rest}"}.get(kind, endpoint)


@dataclass(frozen=True, slots=True)
class FleetVehicle:
    """One vehicle of a fleet (see the module docstring for the numbering)."""

    index: int                      # k, 0 .. count-1
    instance: int                   # I = base instance + k
    system_id: int                  # 1 + I
    seed: int                       # plant seed: base seed + k
    home: GeoPoint                  # deg, deg, m AMSL
    offset_enu_m: tuple[float, float]  # (east, north) m of the home from vehicle 0's
    mavlink: tuple[str, ...]        # the autopilot's endpoints
    zenoh_endpoint: str             # where its plant listens
    key_base: str                   # "<prefix>/<I>": keys <key_base>/sensors|command|truth|clock|sim
    log_subdir: str                 # "" (single vehicle) or "vehicle-<I>"
    overrides: tuple[str, ...] = ()  # --set items for this vehicle only (fleet file)

    @property
    def label(self) -> str:
        return f"vehicle {self.instance}"

    def home_overrides(self) -> list[str]:
        """``--set`` items that give this vehicle its home (none at the base home)."""
        if self.offset_enu_m == (0.0, 0.0):
            return []
        return [f"home.lat_deg={self.home.lat_deg!r}", f"home.lon_deg={self.home.lon_deg!r}",
                f"home.alt_m={self.home.alt_amsl_m!r}"]


def plan_fleet(count: int, base_instance: int, base_seed: int, base_home: GeoPoint,
               line: OffsetLine, listen_host: str, base_port: int, key_prefix: str,
               mavlink: list[str] | None = None,
               file_vehicles: list[FleetFileVehicle] | None = None) -> list[FleetVehicle]:
    """Every vehicle of the fleet; ValueError (a message for the user) when one cannot exist.

    ``base_port``/``listen_host``/``key_prefix``: the ``[link]`` configuration. ``mavlink``: the
    fleet's ``--mavlink`` endpoints (vehicle k gets their ports + 10 k), None for the defaults.
    ``file_vehicles``: a fleet file's vehicles (their offsets replace ``line``; ``count`` must
    be their number).
    """
    if file_vehicles is not None and len(file_vehicles) != count:
        raise ValueError(f"the fleet file lists {len(file_vehicles)} vehicles but --count is {count}")
    if count < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    if base_instance < 0:
        raise ValueError(f"--instance must be >= 0, got {base_instance}")
    last = base_instance + count - 1
    if last > MAX_INSTANCE:
        raise ValueError(f"instances {base_instance}..{last} exceed the maximum instance {MAX_INSTANCE}")
    if base_port + last > 65535:
        raise ValueError(f"link.base_port {base_port} + instance {last} is beyond port 65535")
    if mavlink is None and 14550 + MAVLINK_PORT_STEP * last > 65535:
        raise ValueError(f"instance {last}'s MAVLink ports would be beyond 65535")
    if file_vehicles is not None:
        offsets = [(v.east_m, v.north_m) for v in file_vehicles]
        homes = homes_at_offsets(base_home, offsets)
    else:
        offsets = [line.offset_enu_m(k) for k in range(count)]
        homes = fleet_homes(base_home, count, line)
    out = []
    for k in range(count):
        inst = base_instance + k
        eps = tuple(shift_endpoint(u, k) for u in mavlink) if mavlink else tuple(default_mavlink_endpoints(inst))
        keys = link_keys(key_prefix, inst)
        out.append(FleetVehicle(
            index=k, instance=inst, system_id=1 + inst, seed=base_seed + k, home=homes[k],
            offset_enu_m=offsets[k], mavlink=eps,
            overrides=file_vehicles[k].overrides if file_vehicles is not None else (),
            zenoh_endpoint=f"tcp/{listen_host}:{base_port + inst}", key_base=keys.sensors.rsplit("/", 1)[0],
            log_subdir="" if count == 1 else f"vehicle-{inst}"))
    return out


def fleet_table(vehicles: list[FleetVehicle]) -> list[str]:
    """Lines of the table ``sim-vehicle --count N`` prints: a header, one line per vehicle, a hint."""
    lines = [f"{'inst':>4} {'sysid':>5}  {'home lat, lon (deg), alt (m)':30} {'E,N (m)':>11}  "
             f"{'plant (zenoh)':21} {'keys':9}  MAVLink endpoints"]
    for v in vehicles:
        home = f"{v.home.lat_deg:.7f}, {v.home.lon_deg:.7f}, {v.home.alt_amsl_m:g}"
        off = f"{v.offset_enu_m[0]:.1f},{v.offset_enu_m[1]:.1f}"
        lines.append(f"{v.instance:>4} {v.system_id:>5}  {home:30} {off:>11}  {v.zenoh_endpoint:21} "
                     f"{v.key_base + '/*':9}  {' '.join(v.mavlink)}")
    lines.append("connect a GCS to tcpin:H:P with tcp:H:P, to udpout:H:P by listening on udp:H:P "
                 "(docs/fleet.md: UDP ports are shared between neighbouring instances, TCP is one per vehicle)")
    return lines
