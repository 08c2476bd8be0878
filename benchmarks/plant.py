"""Plant physics and codec speed, in this process: ``sitl.plant.Plant`` frames/s, RK4 steps/s,
the sitl's per-frame work without zenoh, and the plant-link codec (part of ``python -m benchmarks``)."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from autopilot import plant_link as pl  # noqa: E402
from autopilot.samples import RotorCommand  # noqa: E402


def bench_plant(scenario: str, seconds: float) -> dict:
    from autopilot.configuration import load_config
    from sitl.plant import Plant

    cfg = load_config(scenario)
    plant = Plant(cfg, seed=0)
    omega = np.full(4, plant.vehicle.omega_hover_rad_s)
    for _ in range(50):
        plant.advance(omega)
    n = 0
    t0 = time.perf_counter()
    while True:
        for _ in range(100):
            plant.advance(omega)
        n += 100
        el = time.perf_counter() - t0
        if el >= seconds:
            break
    frames_s = n / el
    truth_t0 = time.perf_counter()
    for _ in range(1000):
        plant.truth()
    truth_us = (time.perf_counter() - truth_t0) / 1000 * 1e6
    # Everything sitl does per lockstep frame except zenoh, with sitl.server's own codec: decode
    # the command, step, encode the sensor frame and the truth (CPU time of this thread).
    from sitl.server import decode_command_fast, encode_sensor_frame_fast, encode_truth_fast

    cmd = pl.encode_rotor_command(RotorCommand(0, 0, omega), instance=0, epoch=1, plant_epoch=1)
    w0 = time.thread_time()
    m = 2000
    for _ in range(m):
        c = decode_command_fast(cmd, 0)
        f = plant.advance(c.command.omega_rad_s)
        encode_sensor_frame_fast(f, 0, 1)
        encode_truth_fast(plant.truth_values(), plant.t_us, plant.on_ground, f.frame, 0, 1)
    work_us = (time.thread_time() - w0) / m * 1e6
    return {"scenario": scenario, "model": cfg.scenario.plant.model, "frames_per_s": frames_s,
            "kernel": plant.use_kernel, "kernel_load_s": plant.kernel_load_s,
            "rk4_only_steps_per_s": bench_rk4(plant, seconds),
            "rk4_steps_per_s": frames_s * plant.steps_per_frame, "steps_per_frame": plant.steps_per_frame,
            "frame_us": 1e6 / frames_s, "truth_us": truth_us, "sitl_frame_work_us": work_us,
            "real_time_factor": frames_s * plant.frame_period_us / 1e6}


def bench_rk4(plant, seconds: float) -> float:
    """RK4 steps per second of the pure-Python rigid-body/paper dynamics alone (no wind, sensors,
    framing; the plant's compiled kernel is not used here).

    The command alternates every frame (as from a controller), so the rotor lag is always active.
    """
    dyn = plant.dynamics
    dyn.ground_enabled = False
    dyn.on_ground = False
    hover = plant.vehicle.omega_hover_rad_s
    cmds = [plant.model.clip_command([hover * 1.0001] * 4), plant.model.clip_command([hover * 0.9999] * 4)]
    spf = plant.steps_per_frame
    f_ext = (0.1, 0.0, -0.05)
    n = 0
    t0 = time.perf_counter()
    while True:
        for k in range(1000):
            dyn.step(cmds[(k // spf) & 1], f_ext)
        n += 1000
        el = time.perf_counter() - t0
        if el >= seconds:
            return n / el


def bench_codec(n: int = 20000) -> dict:
    from autopilot.samples import ImuSample, PositionSample, SensorFrame

    f = SensorFrame(1, 4000, ImuSample(4000, np.zeros(3), np.array([0, 0, 9.81])),
                    PositionSample(4000, np.zeros(3)))
    cmd = RotorCommand(1, 4000, np.full(4, 226.0))
    t0 = time.perf_counter()
    for _ in range(n):
        pl.decode_sensor_frame(pl.encode_sensor_frame(f, instance=0, epoch=1))
    t1 = time.perf_counter()
    for _ in range(n):
        pl.decode_rotor_command(pl.encode_rotor_command(cmd, instance=0, epoch=1, plant_epoch=1))
    t2 = time.perf_counter()
    return {"sensor_encode_decode_us": (t1 - t0) / n * 1e6, "command_encode_decode_us": (t2 - t1) / n * 1e6}
