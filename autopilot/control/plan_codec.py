"""The zenoh encoding of :class:`~autopilot.control.plan.ControllerPlan` (key
``<prefix>/<I>/plan``; layout in ``docs/plant-link.md``, "The controller's plan").

Little-endian, one message per plan::

    offset  size  field
    0       4     magic b"QPLN"
    4       2     version (1)
    6       2     instance
    8       8     outer_t_us (u64, simulated us)
    16      8     inner_t_us (u64)
    24      8     outer_dt_s (f64)
    32      8     inner_dt_s (f64)
    40      8     yaw_rad (f64, ENU)
    48      2     hp   (outer prediction points)
    50      2     hu   (outer planned inputs)
    52      2     hpi  (inner prediction points)
    54      2     hui  (inner planned inputs)
    56      ...   f64 arrays, row-major: position_enu_m (hp, 3), velocity_enu_m_s (hp, 3),
                  reference_enu_m (hp, 3), outer_inputs (hu, 3), attitude_rad (hpi, 3),
                  body_rates_rad_s (hpi, 3), inner_inputs (hui, 3)

Pure: bytes in, bytes out.
"""

from __future__ import annotations

import struct

import numpy as np

from autopilot.control.plan import ControllerPlan

PLAN_MAGIC = b"QPLN"
PLAN_VERSION = 1
_HEADER = struct.Struct("<4sHHQQdddHHHH")
PLAN_HEADER_BYTES = _HEADER.size  # 56


class PlanDecodeError(ValueError):
    """Bytes that are not a plan message of this version (the reason says which part)."""


def encode_plan(plan: ControllerPlan, instance: int = 0) -> bytes:
    """The message of ``plan`` for vehicle ``instance``."""
    hp, hu = plan.position_enu_m.shape[0], plan.outer_inputs.shape[0]
    hpi, hui = plan.attitude_rad.shape[0], plan.inner_inputs.shape[0]
    head = _HEADER.pack(PLAN_MAGIC, PLAN_VERSION, int(instance) & 0xFFFF, int(plan.outer_t_us),
                        int(plan.inner_t_us), float(plan.outer_dt_s), float(plan.inner_dt_s),
                        float(plan.yaw_rad), hp, hu, hpi, hui)
    body = np.concatenate([np.asarray(a, dtype="<f8").reshape(-1) for a in (
        plan.position_enu_m, plan.velocity_enu_m_s, plan.reference_enu_m, plan.outer_inputs,
        plan.attitude_rad, plan.body_rates_rad_s, plan.inner_inputs)])
    return head + body.tobytes()


def decode_plan(data: bytes) -> tuple[int, ControllerPlan]:
    """(instance, plan) of a plan message.

    Raises:
        PlanDecodeError: too short, wrong magic or version, or a length that does not match the
            array sizes of its header.
    """
    if len(data) < PLAN_HEADER_BYTES:
        raise PlanDecodeError(f"plan message of {len(data)} bytes is shorter than its {PLAN_HEADER_BYTES}-byte header")
    magic, version, instance, t_out, t_in, dt_out, dt_in, yaw, hp, hu, hpi, hui = _HEADER.unpack_from(data)
    if magic != PLAN_MAGIC:
        raise PlanDecodeError(f"not a plan message (magic {magic!r})")
    if version != PLAN_VERSION:
        raise PlanDecodeError(f"plan message version {version}, this reader knows {PLAN_VERSION}")
    rows = (hp, hp, hp, hu, hpi, hpi, hui)
    n = 3 * sum(rows)
    if len(data) != PLAN_HEADER_BYTES + 8 * n:
        raise PlanDecodeError(f"plan message of {len(data)} bytes; its header says {PLAN_HEADER_BYTES + 8 * n}")
    flat = np.frombuffer(data, dtype="<f8", count=n, offset=PLAN_HEADER_BYTES).astype(float)
    parts, k = [], 0
    for r in rows:
        parts.append(flat[k:k + 3 * r].reshape(r, 3))
        k += 3 * r
    pos, vel, ref, u_out, att, rates, u_in = parts
    return int(instance), ControllerPlan(
        outer_t_us=int(t_out), outer_dt_s=float(dt_out), position_enu_m=pos, velocity_enu_m_s=vel,
        reference_enu_m=ref, outer_inputs=u_out, yaw_rad=float(yaw), inner_t_us=int(t_in),
        inner_dt_s=float(dt_in), attitude_rad=att, body_rates_rad_s=rates, inner_inputs=u_in)
