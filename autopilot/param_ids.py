"""Parameter ids: the rule that names a configuration key as a MAVLink parameter, and the
explicit names (pure: strings in, strings out; :mod:`autopilot.param_registry` builds the registry).

Ids are a public interface (ground-station parameter files, scripts): at most 16 characters
(MAVLink's limit), unique (checked when the registry is built), and reading like PX4's or
ArduPilot's (``EKF_ALGN_ACC_DEV``, ``MPC_IN_OMEGA_MIN``). They come from the dotted
configuration keys by one rule, with the explicit names of ``PARAM_ID_OVERRIDES`` where the rule
would have to cut words:

1. The first segment becomes a prefix: ``controller`` -> ``MPC``, ``estimator`` -> ``EKF``,
   ``navigation`` -> ``NAV``, ``failsafe`` -> ``FS``, ``vehicle`` -> ``VEH``, ``home`` ->
   ``HOME``, ``failure`` -> ``SYS_FAILURE`` (PX4's failure-injection prefix).
2. Each inner section segment is shortened to its first three letters, or to ``SECTION_ABBREV``
   where listed (``inner`` -> ``IN``, ``outer`` -> ``OUT``).
3. The leaf name loses its trailing unit words (``rate_hz`` -> ``rate``, ``mass_kg`` -> ``mass``)
   and its words are written in full joined by ``_`` (``VEH_ARM_LENGTH``). When that does not fit,
   the generator (:func:`generated_id`, the reference shown by ``python -m autopilot.param_registry``
   for a new key) cuts each word to 4, 3, 2 letters, then runs them together, then takes the
   initials -- ids like ``EKF_AL_MA_AC_DE`` that nobody can read, so such a key must be named in
   ``PARAM_ID_OVERRIDES`` instead (the tests enforce it: every other id is the full-word form).
4. A tuple element gets its index appended (``_0``, ``_1``, ...; joined without ``_`` when that is
   needed to fit): ``MPC_OUT_POS_W_2``.
"""

from __future__ import annotations

import re
from typing import Protocol

from autopilot.sim_forwarder import SIM_PARAM_IDS


class _NamedSpec(Protocol):
    """What :func:`naming_table` reads of a parameter spec."""

    param_id: str
    key: str


PARAM_ID_MAX_LEN = 16

#: Config sections exposed as parameters, with their id prefix.
SECTION_PREFIX: dict[str, str] = {
    "controller": "MPC",
    "estimator": "EKF",
    "navigation": "NAV",
    "failsafe": "FS",
    "vehicle": "VEH",
    "home": "HOME",
    "failure": "SYS_FAILURE",
    "sim": "SIM",
}


SECTION_ABBREV: dict[str, str] = {
    "outer": "OUT",
    "inner": "IN",
    "observer": "OBS",
    "solver": "SOL",
    "weights": "W",
    "limits": "LIM",
    "process_noise": "PN",
    "measurement_noise": "MN",
    "initial": "INI",
}


#: The explicit names: every key whose full-word id (rule 3's first form) does not fit in 16
#: characters, or reads badly, is named here by hand, PX4/ArduPilot style (``_W`` weight,
#: ``_TAU`` time constant, ``_B_`` bias, ``P0`` initial sigma, ``HP``/``HC`` horizons, ``DU``
#: the paper's Delta-u). A tuple key's name gets ``_<i>`` appended per element. The test suite
#: requires every other id to be the full-word form, so a new key whose name the rule would cut
#: to letters (``EKF_AL_MA_AC_DE``) fails until it is named here. Renaming an id breaks ground
#: station files and scripts: these are a public interface.
PARAM_ID_OVERRIDES: dict[str, str] = {
    # -- controller (PX4's MPC_ prefix; IN inner attitude MPC, OUT outer position MPC) --
    "controller.disturbance_compensation": "MPC_DIST_COMP",
    "controller.inner_rate_hz": "MPC_IN_RATE_HZ",
    "controller.outer_rate_hz": "MPC_OUT_RATE_HZ",
    "controller.inner.prediction_horizon": "MPC_IN_HP",
    "controller.inner.control_horizon": "MPC_IN_HC",
    "controller.inner.angle_limit_rad": "MPC_IN_TILT_MAX",
    "controller.inner.angle_weight": "MPC_IN_ANG_W",
    "controller.inner.rate_weight": "MPC_IN_RATE_W",
    "controller.inner.du_weight": "MPC_IN_DU_W",
    "controller.inner.du_max_nm": "MPC_IN_DU_TRQ",
    "controller.inner.min_rotor_speed_rad_s": "MPC_IN_OMEGA_MIN",
    "controller.inner.motor_time_constant_s": "MPC_IN_MOT_TAU",
    "controller.inner.relinearize_tolerance": "MPC_IN_LIN_TOL",
    "controller.inner.slack_weight_linear": "MPC_IN_SLACK_L1",
    "controller.inner.slack_weight_quadratic": "MPC_IN_SLACK_L2",
    "controller.inner.soft_limit_stride": "MPC_IN_SOFT_STEP",
    "controller.outer.prediction_horizon": "MPC_OUT_HP",
    "controller.outer.control_horizon": "MPC_OUT_HC",
    "controller.outer.angle_limit_rad": "MPC_OUT_TILT_MAX",
    "controller.outer.position_weight": "MPC_OUT_POS_W",
    "controller.outer.velocity_weight": "MPC_OUT_VEL_W",
    "controller.outer.du_weight": "MPC_OUT_DU_W",
    "controller.outer.du_max_thrust_n": "MPC_OUT_DU_THR",
    "controller.outer.du_max_angle_rad": "MPC_OUT_DU_ANG",
    "controller.outer.attitude_time_constant_s": "MPC_OUT_ATT_TAU",
    "controller.outer.relinearize_tolerance": "MPC_OUT_LIN_TOL",
    "controller.outer.thrust_min_n": "MPC_OUT_THR_MIN",
    "controller.observer.bandwidth_rad_s": "MPC_OBS_BW",
    "controller.observer.max_accel_m_s2": "MPC_OBS_ACC_MAX",
    "controller.solver.adaptive_rho": "MPC_SOL_RHO_AUTO",
    "controller.solver.adaptive_rho_interval": "MPC_SOL_RHO_ITER",
    "controller.solver.check_termination": "MPC_SOL_TERM_CHK",
    "controller.solver.polishing": "MPC_SOL_POLISH",
    "controller.solver.warm_starting": "MPC_SOL_WARM",
    # -- estimator (PX4 EKF2_ style: _NOISE sigma, _B_WALK bias random walk, _GATE chi-square) --
    "estimator.accel_bias_walk_m_s2_sqrt_s": "EKF_ACCEL_B_WALK",
    "estimator.gyro_bias_walk_rad_s_sqrt_s": "EKF_GYRO_B_WALK",
    "estimator.baro_bias_walk_m_sqrt_s": "EKF_BARO_B_WALK",
    "estimator.position_noise_m": "EKF_POS_NOISE",
    "estimator.heading_noise_rad": "EKF_HEAD_NOISE",
    "estimator.position_gate_chi2": "EKF_POS_GATE",
    "estimator.heading_gate_chi2": "EKF_HDG_GATE",
    "estimator.baro_gate_chi2": "EKF_BARO_GATE",
    "estimator.disturbance_gate_chi2": "EKF_DIST_GATE",
    "estimator.disturbance_meas_noise_m_s2": "EKF_DIST_NOISE",
    "estimator.disturbance_limit_m_s2": "EKF_DIST_LIMIT",
    "estimator.disturbance_update_every_n_imu": "EKF_DIST_N_IMU",
    "estimator.disturbance_min_thrust_fraction": "EKF_DIST_MIN_THR",
    "estimator.disturbance_reset_after_rejections": "EKF_DIST_RST_REJ",
    "estimator.thrust_lag_time_constant_s": "EKF_THR_LAG_TAU",
    "estimator.disturbance_walk_m_s2_sqrt_s": "EKF_DIST_WALK",
    "estimator.thrust_gain_estimation": "EKF_THR_GAIN_EN",
    "estimator.thrust_gain_init_std": "EKF_THR_GAIN_STD",
    "estimator.thrust_gain_meas_noise_m_s2": "EKF_THR_GAIN_NSE",
    "estimator.thrust_gain_walk_per_sqrt_s": "EKF_THR_GAIN_WLK",
    "estimator.converged_pos_std_m": "EKF_CONV_POS_STD",
    "estimator.converged_vel_std_m_s": "EKF_CONV_VEL_STD",
    "estimator.converged_att_std_rad": "EKF_CONV_ATT_STD",
    "estimator.init_pos_std_m": "EKF_P0_POS",
    "estimator.init_vel_std_m_s": "EKF_P0_VEL",
    "estimator.init_tilt_std_rad": "EKF_P0_TILT",
    "estimator.init_yaw_std_rad": "EKF_P0_YAW",
    "estimator.init_gyro_bias_std_rad_s": "EKF_P0_GYR_BIAS",
    "estimator.init_accel_bias_std_m_s2": "EKF_P0_ACC_BIAS",
    "estimator.init_disturbance_std_m_s2": "EKF_P0_DIST",
    "estimator.init_baro_bias_std_m": "EKF_P0_BARO_BIAS",
    "estimator.init_gate_scale": "EKF_GATE_INIT_SC",
    "estimator.align_duration_s": "EKF_ALGN_TIME",
    "estimator.align_max_gyro_rad_s": "EKF_ALGN_GYR_MAX",
    "estimator.align_max_accel_dev_m_s2": "EKF_ALGN_ACC_DEV",
    "estimator.converged_min_time_s": "EKF_CONV_TIME",
    "estimator.divergence_reject_time_s": "EKF_DIVERGE_TIME",
    "estimator.sensor_timeout_s": "EKF_SENS_TIMEOUT",
    # -- navigation (PX4 NAV_ACC_RAD) --
    "navigation.acceptance_radius_m": "NAV_ACC_RAD",
    "navigation.corner_stop_angle_deg": "NAV_CORNER_ANGLE",
    "navigation.home_row_detect": "NAV_HOMEROW_EN",
    "navigation.home_row_radius_m": "NAV_HOMEROW_RAD",
    "navigation.home_row_alt_tol_m": "NAV_HOMEROW_ALT",
    "navigation.lateral_accel_m_s2": "NAV_LATERAL_ACC",
    "navigation.mission_capacity": "NAV_MAX_ITEMS",
    "navigation.takeoff_min_alt_m": "NAV_TKOFF_MIN",
    # -- vehicle (U1..U4 are the paper's inputs) --
    "vehicle.max_total_thrust_n": "VEH_U1_MAX",
    "vehicle.max_roll_torque_nm": "VEH_U2_MAX",
    "vehicle.max_pitch_torque_nm": "VEH_U3_MAX",
    "vehicle.max_yaw_torque_nm": "VEH_U4_MAX",
    "vehicle.rotor_inertia_kg_m2": "VEH_ROTOR_J",
    # -- failsafe (ArduPilot FS_ style) --
    "failsafe.estimator_timeout_s": "FS_EKF_TIMEOUT",
    "failsafe.plant_timeout_s": "FS_PLANT_TIMEOUT",
    "failsafe.plant_lockstep_timeout_s": "FS_PLANT_LSTEP",
    "failsafe.gcs_action": "FS_GCS_ACT",
    "failsafe.gcs_timeout_s": "FS_GCS_TIMEOUT",
    "failsafe.fence_enabled": "FS_FENCE_EN",
    "failsafe.fence_alt_max_m": "FS_FENCE_ALT",
    "failsafe.fence_radius_m": "FS_FENCE_RAD",
    "failsafe.land_disarm_delay_s": "FS_LAND_DISARM",
    "failsafe.auto_disarm_idle_s": "FS_IDLE_DISARM",
    "failsafe.takeoff_alt_default_m": "FS_TKOFF_ALT",
    "failsafe.overrun_action": "FS_OVR_ACT",
    "failsafe.overrun_max_frac": "FS_OVR_FRAC",
    "failsafe.overrun_timeout_s": "FS_OVR_TIMEOUT",
    "failsafe.overrun_hold_s": "FS_OVR_HOLD",
    # -- failure injection (PX4's SYS_FAILURE_EN; SYS_FAILURE_SIG_S would be 17 characters) --
    "failure.enabled": "SYS_FAILURE_EN",
    "failure.signal_loss_s": "SYS_FAILURE_SIG",
}



#: Trailing words dropped from leaf names because they are units.
UNIT_WORDS = frozenset(
    "m s hz rad kg n nm m2 s2 s3 deg sqrt pct percent ms us mps rps".split()
)



def _words(name: str) -> list[str]:
    words = [w for w in name.lower().split("_") if w]
    while len(words) > 1 and words[-1] in UNIT_WORDS:
        words.pop()
    return words


def _segment(name: str) -> str:
    if name in SECTION_ABBREV:
        return SECTION_ABBREV[name]
    return name.replace("_", "")[:3].upper()


def generated_id(key: str) -> str:
    """The id the systematic rule gives a dotted key (before overrides)."""
    m = re.fullmatch(r"(.*?)(?:\[(\d+)\])?", key)
    assert m is not None
    base, index = m.group(1), m.group(2)
    parts = base.split(".")
    prefix = SECTION_PREFIX.get(parts[0], parts[0][:4].upper())
    inner = [_segment(p) for p in parts[1:-1]]
    words = _words(parts[-1])
    head = "_".join([prefix, *inner])
    suffixes = [""] if index is None else [f"_{index}", f"{index}"]
    leafs = ["_".join(words)]
    leafs += ["_".join(w[:cut] for w in words) for cut in (4, 3, 2)]
    leafs += ["".join(w[:cut] for w in words) for cut in (4, 3, 2)]
    leafs.append("".join(w[0] for w in words))
    for leaf in leafs:
        for suffix in suffixes:
            candidate = f"{head}_{leaf}{suffix}".upper()
            if len(candidate) <= PARAM_ID_MAX_LEN:
                return candidate
    # Last resort: truncate (a collision check will catch a clash).
    return f"{head}_{''.join(w[0] for w in words)}{suffixes[-1]}".upper()[:PARAM_ID_MAX_LEN]


def full_word_id(key: str) -> str | None:
    """The id of rule 3's first form (every leaf word in full), or None when it does not fit.

    Every id that is not in ``PARAM_ID_OVERRIDES`` must be of this form (tested): the cut forms
    the rule falls back to are the reference for naming a key by hand, never a public name.
    """
    m = re.fullmatch(r"(.*?)(?:\[(\d+)\])?", key)
    assert m is not None
    base, index = m.group(1), m.group(2)
    parts = base.split(".")
    prefix = SECTION_PREFIX.get(parts[0], parts[0][:4].upper())
    head = "_".join([prefix, *(_segment(p) for p in parts[1:-1])])
    candidate = f"{head}_{'_'.join(_words(parts[-1]))}{'' if index is None else '_' + index}".upper()
    return candidate if len(candidate) <= PARAM_ID_MAX_LEN else None


def param_id_for(key: str) -> str:
    """The parameter id of a dotted key (``[i]`` suffix for tuple elements)."""
    if key in SIM_PARAM_IDS:
        return SIM_PARAM_IDS[key]
    if key in PARAM_ID_OVERRIDES:
        return PARAM_ID_OVERRIDES[key]
    m = re.fullmatch(r"(.*)\[(\d+)\]", key)
    if m and m.group(1) in PARAM_ID_OVERRIDES:
        base = PARAM_ID_OVERRIDES[m.group(1)]
        sep = "_" if len(base) + 1 + len(m.group(2)) <= PARAM_ID_MAX_LEN else ""
        return f"{base}{sep}{m.group(2)}"[:PARAM_ID_MAX_LEN]
    return generated_id(key)



def naming_table(specs: "list[_NamedSpec]") -> str:
    """key, id and where the id comes from (the rule, or an explicit name and what the rule gives)."""
    rows = []
    for s in specs:
        auto = generated_id(s.key)
        if s.key in SIM_PARAM_IDS:
            how = "the SIM table (autopilot/plant_link/sim_settings.py)"
        else:
            how = "rule" if auto == s.param_id else f"explicit (rule: {auto})"
        rows.append(f"{s.param_id:<16} {s.key:<48} {how}")
    return "\n".join(rows)
