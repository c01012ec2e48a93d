"""Simulated SmartWheel: forces, moments, wheel angle and raw channels at 240 Hz.

Clock: the wheel's device clock starts near 0 (``TrialParams.wheel_start_s``) and runs at
``rate_hz``; sample ``j`` is at ``t_wheel = device_time_ns / 1e9`` and its marker-clock time
is ``t_marker = offset_s + t_wheel * (1 + drift_ppm * 1e-6)`` (the shared clock model).

Force of a push of duration T starting at ``t0`` (``s = (t - t0) / T`` in [0, 1])::

    |F| = peak * sin(pi * s**0.8) ** 0.6

zero exactly at the true push start and end, with a near-vertical onset and release so that
the 5 N start and 2 N end thresholds are crossed within 1 ms of the true instants (peak >=
60 N). Wheel-frame components (hub frame: x forward, y up, z axle/lateral): tangential
``Fx = c |F|`` (c rising from ``tangential_fraction - 0.05`` to ``+ 0.05`` through the push),
lateral ``Fz = 0.15 |F|``, radial ``Fy = -sqrt(1 - c^2 - 0.15^2) |F|``; propulsive moment
``Mz = 0.27 m x Fx`` (positive for propulsion on either side); ``Mx = 0.03 Fy``,
``My = -0.03 Fx``. Contacts that are not pushes (taps, braking; ``Timeline.contact_*``) have
the same ``|F|`` profile and a constant tangential fraction of their own. Optional offsets (``force_offset_n``) are sines of the wheel angle, as a
mis-zeroed wheel gives. Noise: 0.3 N per force component (|noise| ~ 0.5 N), 0.03 N m per
moment. Raw channels: ``rint(2048 + [F, M] @ SMARTWHEEL_CALIBRATION.T)`` clipped to 0..4095.
"""

from __future__ import annotations

import numpy as np

from pipeline.io.trial import WheelStream
from pipeline.simulate.params import (
    PUSHRIM_RADIUS_M,
    ROLES,
    WHEEL_RADIUS_M,
    ParticipantParams,
    TrialParams,
    baseline_rng,
    trial_params,
)
from pipeline.simulate.timeline import Timeline

__all__ = ["SMARTWHEEL_CALIBRATION", "contact_profile", "force_profile", "simulate_baseline",
           "simulate_wheel"]

#: Fixed linear calibration, counts per N (columns Fx, Fy, Fz) and per N m (Mx, My, Mz),
#: rows = raw channels 1..6. Raw = rint(2048 + C @ [Fx, Fy, Fz, Mx, My, Mz]), 12-bit.
SMARTWHEEL_CALIBRATION = np.array(
    [
        [8.0, 0.4, 0.0, 0.0, 0.0, 1.0],
        [0.3, 8.0, 0.2, 0.0, 0.0, 0.0],
        [0.0, 0.2, 8.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 40.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0, 40.0, 0.0],
        [0.2, 0.0, 0.0, 0.0, 0.0, 40.0],
    ]
)
FORCE_NOISE_N = 0.3
MOMENT_NOISE_NM = 0.03
_GAMMA = 0.8
_Q = 0.6
_LATERAL = 0.15


def force_profile(tl: Timeline, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free total force |F| (N) and push progress ``s`` (NaN outside pushes) at ``t``."""
    idx = np.searchsorted(tl.push_start_s, t, side="right") - 1
    ok = idx >= 0
    idx = np.where(ok, idx, 0)
    start, end = tl.push_start_s[idx], tl.push_end_s[idx]
    inside = ok & (t < end) & (t >= start)
    s = np.where(inside, (t - start) / (end - start), np.nan)
    with np.errstate(invalid="ignore"):
        g = np.sin(np.pi * np.where(inside, s, 0.0) ** _GAMMA).clip(0.0, None) ** _Q
    return np.where(inside, tl.push_peak_n[idx] * g, 0.0), s


def contact_profile(tl: Timeline, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free total force |F| (N) of the contacts that are not pushes and their
    tangential fraction (NaN outside them) at ``t``."""
    mag = np.zeros(t.shape)
    frac = np.full(t.shape, np.nan)
    for s0, s1, peak, c in zip(tl.contact_start_s, tl.contact_end_s, tl.contact_peak_n,
                               tl.contact_tangential, strict=True):
        inside = (t >= s0) & (t < s1)
        s = (t[inside] - s0) / (s1 - s0)
        mag[inside] = peak * np.sin(np.pi * s**_GAMMA).clip(0.0, None) ** _Q
        frac[inside] = c
    return mag, frac


def _add_offsets(forces: np.ndarray, moments: np.ndarray, angle: np.ndarray, ph: np.ndarray,
                 a: float) -> None:
    """Add the wheel-angle dependent offsets of amplitude ``a`` (N) in place."""
    forces[:, 0] += a * np.sin(angle + ph[0])
    forces[:, 1] += a * np.cos(angle + ph[1])
    forces[:, 2] += 0.5 * a * np.sin(angle + ph[2])
    moments[:, 2] += 0.05 * a * np.sin(angle + ph[3])


def _raw_channels(forces: np.ndarray, moments: np.ndarray) -> np.ndarray:
    raw = 2048.0 + np.concatenate([forces, moments], axis=1) @ SMARTWHEEL_CALIBRATION.T
    return np.clip(np.rint(raw), 0.0, 4095.0)


def simulate_baseline(
    participant: str,
    sprint: int,
    seed: int,
    side: str = "right",
    role: str = "primary",
    *,
    duration_s: float = 20.0,
    force_offset_n: float = 1.0,
    rate_hz: float = 240.0,
    noise: bool = True,
) -> WheelStream:
    """A baseline recording of the SmartWheel of a simulated trial: nobody touches the rim
    while the wheel is turned by hand (0.4 rev/s from the trial's start angle), so it records
    the trial wheel's offsets (the same ``force_offset_n`` sines of the wheel angle as
    :func:`simulate_wheel` with the same ``participant``, ``sprint``, ``seed`` and ``role``)
    plus noise (its own seeded generator). Device clock from 0."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    tp = trial_params(participant, sprint, seed)
    side_i = ROLES.index(role)
    n = int(round(duration_s * rate_hz))
    j = np.arange(n, dtype=np.int64)
    dev_ns = np.rint(j * (1e9 / rate_hz)).astype(np.int64)
    angle = tp.wheel_angle0_rad + side_i * 1.0 + 2.0 * np.pi * 0.4 * (dev_ns / 1e9)
    forces = np.zeros((n, 3))
    moments = np.zeros((n, 3))
    if force_offset_n:
        _add_offsets(forces, moments, angle, tp.offset_phases[side_i], force_offset_n)
    if noise:
        rng = baseline_rng(participant, sprint, seed, role)
        forces += rng.normal(0.0, FORCE_NOISE_N, forces.shape)
        moments += rng.normal(0.0, MOMENT_NOISE_NM, moments.shape)
    return WheelStream(side=side, sample=j, device_time_ns=dev_ns, log_time_ns=dev_ns.copy(),
                       forces=forces, moments=moments, angle_rad=angle,
                       channels=_raw_channels(forces, moments), rate_hz=rate_hz)


def simulate_wheel(
    side: str,
    role: str,
    pp: ParticipantParams,
    tp: TrialParams,
    tl: Timeline,
    marker_t0_ns: int,
    rng: np.random.Generator,
    timing_rng: np.random.Generator,
    rate_hz: float = 240.0,
    noise: bool = True,
    force_offset_n: float = 1.0,
) -> WheelStream:
    """The SmartWheel stream of ``side`` (see the module docstring for the model).

    ``role`` (``"primary"`` for the recorded side, ``"secondary"`` for the other wheel)
    selects the clock and gain parameters in ``tp``, so a left trial's wheel equals the right
    trial's wheel with the same seed (apart from its side).

    ``marker_t0_ns`` is the device time of the first marker frame; the wheel covers from
    before it (it starts ``wheel_start_s`` on its own clock, before the mocap) to
    ``wheel_lag_s`` after the last marker frame.
    """
    offset = tp.wheel_offset_s[role]
    k = 1.0 + tp.wheel_drift_ppm[role] * 1e-6
    t0_marker = marker_t0_ns / 1e9
    w0_ns = int(round(tp.wheel_start_s[role] * 1e9))
    t_last = t0_marker + tl.end_s + tp.wheel_lag_s[role]
    n = int(np.floor(((t_last - offset) / k - w0_ns / 1e9) * rate_hz)) + 1
    j = np.arange(n, dtype=np.int64)
    dev_ns = w0_ns + np.rint(j * (1e9 / rate_hz)).astype(np.int64)
    t_marker = offset + (dev_ns / 1e9) * k
    t = t_marker - t0_marker  # simulation time

    mag, s = force_profile(tl, t)
    mag = mag * tp.wheel_gain[role]
    c = pp.tangential_fraction + 0.1 * (np.nan_to_num(s, nan=0.5) - 0.5)
    if tl.contact_start_s.size:
        cmag, cfrac = contact_profile(tl, t)
        touching = ~np.isnan(cfrac)
        mag = mag + cmag * tp.wheel_gain[role]
        c = np.where(touching, cfrac, c)
    radial = np.sqrt(1.0 - c * c - _LATERAL**2)
    forces = np.stack([c * mag, -radial * mag, _LATERAL * mag], axis=1)
    moments = np.stack(
        [0.03 * forces[:, 1], -0.03 * forces[:, 0], PUSHRIM_RADIUS_M * forces[:, 0]], axis=1
    )
    side_i = 0 if role == "primary" else 1
    angle = tp.wheel_angle0_rad + side_i * 1.0 + tl.displacement(t) / WHEEL_RADIUS_M
    if force_offset_n:
        _add_offsets(forces, moments, angle, tp.offset_phases[side_i], force_offset_n)
    if noise:
        forces += rng.normal(0.0, FORCE_NOISE_N, forces.shape)
        moments += rng.normal(0.0, MOMENT_NOISE_NM, moments.shape)
    channels = _raw_channels(forces, moments)
    latency = np.rint(timing_rng.normal(3e6, 1e6, n)).astype(np.int64)
    log_ns = tp.recorder_epoch_ns + np.rint(t_marker * 1e9).astype(np.int64) + latency
    log_ns = np.maximum.accumulate(log_ns)
    return WheelStream(
        side=side,
        sample=j,
        device_time_ns=dev_ns,
        log_time_ns=log_ns,
        forces=forces,
        moments=moments,
        angle_rad=angle,
        channels=channels,
        rate_hz=rate_hz,
    )
