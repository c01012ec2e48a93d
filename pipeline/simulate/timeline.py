"""The sprint timeline: pushes, recoveries, chair displacement and the cycle phase.

Times here are *simulation time* in seconds on the marker clock, 0 at the first marker
frame (the ``time_s`` convention). The chair displacement ``x(t)`` along the lab +x axis is
piecewise closed form, one segment per push, recovery, glide, brake, return or still phase::

    x(t) = x0 + b1 dt + b2 dt^2 + b3 (1 - cos(w dt)) + b4 sin(w dt),   dt = t - t0

* push of duration T from speed u gaining dv: speed ``u + dv (s - sin(2 pi s) / (2 pi))``,
  ``s = dt / T`` (acceleration ``dv/T (1 - cos 2 pi s)``, zero at contact and release);
* recovery, glide and brake: constant deceleration;
* return (long trials only): the chair is rolled back to the start line between sprints,
  ``x = x0 - D (s - sin(2 pi s) / (2 pi))``, so that markers stay inside the lab;
* still: at rest.

The cycle phase ``phi`` (piecewise linear, cumulative) is ``n`` at the start of push ``n + 1``,
``n + 0.5`` at its end and ``n + 1`` at the next push start; it stays constant while the
participant does not propel. All arm and trunk patterns are periodic functions of ``phi``.

A sprint: ``still_s`` at rest, then pushes until the chair has passed 9 m (the push under
way is completed), then the arm recovers once and the chair glides. With ``duration_s``,
sprints repeat (sprint, glide 0.5 s, brake to rest, pause, roll back, still 1 s, sprint...)
until the duration is covered.

Contacts that are not pushes (off by default; the draws come from their own generator, so
that everything else is the same with or without them):

* ``taps``: 1 or 2 synchronisation taps on the pushrim while the chair stands still before
  each sprint: 0.05-0.12 s, peak 30-50 N, mostly radial (tangential fraction -0.2..0.15, so
  a mean Mz near 0); the chair does not move;
* ``stop``: after the last push of each sprint the athlete brakes with the hand on the rim
  (tangential fraction -0.55..-0.75, peak 45-80 N, so Mz < 0). Single sprint: the glide is
  replaced, 0.05-0.2 s after the arm's recovery, by a braking segment of 0.6-1.2 s (cut so
  that it ends 0.05 s before the last marker frame) that slows the chair at the trial's
  ``brake_decel`` (to rest at most), then the glide resumes; the marker recording keeps its
  length.
  Repeated sprints: the contact spans the existing brake to rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.simulate.params import SPRINT_DISTANCE_M, ParticipantParams, TrialParams

__all__ = ["Timeline", "build_timeline"]

_TWO_PI = 2.0 * np.pi
#: Deceleration while gliding after the sprint (m/s^2): rolling resistance and drag.
GLIDE_DECEL = 0.25


@dataclass(frozen=True)
class Timeline:
    """Piecewise description of one trial (see the module docstring).

    Attributes
    ----------
    seg_t0, seg_x0, seg_b1, seg_b2, seg_b3, seg_b4, seg_w
        (S,) segment start times (s), start displacements (m) and coefficients.
    push_start_s, push_end_s
        (P,) true push instants (s): where the noise-free force leaves and returns to 0.
    push_peak_n
        (P,) peak total force of each push (N), before the per-wheel gain.
    push_sprint
        (P,) int, 1-based index of the sprint (within the trial) each push belongs to.
    push_in_sprint
        (P,) int, 1-based push number within its sprint.
    phi_t, phi_v
        Breakpoints of the cumulative cycle phase.
    end_s
        Time of the last marker frame (s).
    contact_start_s, contact_end_s, contact_peak_n, contact_tangential, contact_kind
        (C,) the contacts that are not pushes (module docstring): start and end (s), peak
        total force (N, before the per-wheel gain), tangential fraction of the force
        (``Fx = c |F|``; negative: braking) and kind (``"tap"`` or ``"braking"``); empty
        unless asked for.
    """

    seg_t0: np.ndarray
    seg_x0: np.ndarray
    seg_b1: np.ndarray
    seg_b2: np.ndarray
    seg_b3: np.ndarray
    seg_b4: np.ndarray
    seg_w: np.ndarray
    push_start_s: np.ndarray
    push_end_s: np.ndarray
    push_peak_n: np.ndarray
    push_sprint: np.ndarray
    push_in_sprint: np.ndarray
    phi_t: np.ndarray
    phi_v: np.ndarray
    end_s: float
    contact_start_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_end_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_peak_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_tangential: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_kind: tuple[str, ...] = ()

    def _seg(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = np.searchsorted(self.seg_t0, t, side="right") - 1
        idx = np.clip(idx, 0, self.seg_t0.size - 1)
        return idx, t - self.seg_t0[idx]

    def displacement(self, t: np.ndarray) -> np.ndarray:
        """Chair displacement (m) along +x from its start position, at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)
        i, dt = self._seg(t)
        w = self.seg_w[i]
        return (
            self.seg_x0[i]
            + self.seg_b1[i] * dt
            + self.seg_b2[i] * dt * dt
            + self.seg_b3[i] * (1.0 - np.cos(w * dt))
            + self.seg_b4[i] * np.sin(w * dt)
        )

    def speed(self, t: np.ndarray) -> np.ndarray:
        """Chair speed (m/s) along +x at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)
        i, dt = self._seg(t)
        w = self.seg_w[i]
        return (
            self.seg_b1[i]
            + 2.0 * self.seg_b2[i] * dt
            + self.seg_b3[i] * w * np.sin(w * dt)
            + self.seg_b4[i] * w * np.cos(w * dt)
        )

    def phase(self, t: np.ndarray) -> np.ndarray:
        """Cumulative cycle phase ``phi`` (cycles) at times ``t`` (s)."""
        return np.interp(np.asarray(t, dtype=np.float64), self.phi_t, self.phi_v)

    @property
    def n_pushes(self) -> int:
        return int(self.push_start_s.size)


class _Builder:
    def __init__(self) -> None:
        self.t = 0.0
        self.x = 0.0
        self.v = 0.0
        self.segs: list[tuple[float, ...]] = []
        self.pushes: list[tuple[float, float, float, int, int]] = []
        self.phi: list[tuple[float, float]] = [(0.0, 0.0)]
        self.c = 0.0  # cumulative phase at the current time
        self.contacts: list[tuple[float, float, float, float, str]] = []

    def seg(self, T: float, b1: float, b2: float, b3: float, b4: float, w: float) -> None:
        self.segs.append((self.t, self.x, b1, b2, b3, b4, w))
        self.x += b1 * T + b2 * T * T + b3 * (1.0 - np.cos(w * T)) + b4 * np.sin(w * T)
        self.v = b1 + 2.0 * b2 * T + b3 * w * np.sin(w * T) + b4 * w * np.cos(w * T)
        self.t += T

    def still(self, T: float) -> None:
        self.seg(T, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.v = 0.0

    def push(self, T: float, dv: float) -> None:
        w = _TWO_PI / T
        self.phi.append((self.t, self.c))
        self.seg(T, self.v, dv / (2.0 * T), -dv * T / (_TWO_PI**2), 0.0, w)
        self.c += 0.5
        self.phi.append((self.t, self.c))

    def decel(self, T: float, a: float) -> None:
        self.seg(T, self.v, -0.5 * a, 0.0, 0.0, 0.0)

    def brake(self, T: float, dv: float) -> None:
        """Speed change ``dv`` (< 0) over T with the push's smooth profile; phase unchanged."""
        self.seg(T, self.v, dv / (2.0 * T), -dv * T / (_TWO_PI**2), 0.0, _TWO_PI / T)

    def arm_recovery(self, T: float) -> None:
        """Phase goes to the next integer over T (chair segments added separately)."""
        self.c = np.floor(self.c) + 1.0
        self.phi.append((self.t + T, self.c))


def _sprint(b: _Builder, pp: ParticipantParams, rng: np.random.Generator, sprint: int,
            glide_s: float) -> None:
    """Pushes from rest until 9 m are passed, then the arm recovery and a glide."""
    start_x = b.x
    k = 0
    while True:
        decay = np.exp(-k / pp.tau_cycles)
        T = (pp.push_last_s + (pp.push_first_s - pp.push_last_s) * decay) * (
            1.0 + 0.03 * rng.standard_normal()
        )
        dv = pp.push_gain * max(pp.v_max - b.v, 0.05) * (1.0 + 0.05 * rng.standard_normal())
        peak = pp.peak_force_n * (1.0 + 0.35 * np.exp(-k / 1.5)) * (
            1.0 + 0.05 * rng.standard_normal()
        )
        R = (pp.rec_last_s + (pp.rec_first_s - pp.rec_last_s) * decay) * (
            1.0 + 0.03 * rng.standard_normal()
        )
        t0 = b.t
        b.push(T, dv)
        b.pushes.append((t0, b.t, float(np.clip(peak, 66.0, 165.0)), sprint, k + 1))
        k += 1
        if b.x - start_x >= SPRINT_DISTANCE_M:
            b.arm_recovery(R)
            b.decel(max(glide_s, R), GLIDE_DECEL)
            return
        b.arm_recovery(R)
        b.decel(R, pp.rec_decel)
        if b.x - start_x >= SPRINT_DISTANCE_M:  # passed 9 m while recovering: no more push
            b.decel(glide_s, GLIDE_DECEL)
            return


def _taps(b: _Builder, crng: np.random.Generator, taps: int, t0: float, still: float) -> None:
    """``taps`` taps spread over the still phase [t0, t0 + still] (0.1 s after its start,
    0.3 s before its end)."""
    if taps <= 0:
        return
    w0, w = t0 + 0.1, still - 0.4
    for j in range(taps):
        d = float(crng.uniform(0.05, 0.12))
        s = w0 + (j + 0.5) * w / taps - d / 2
        b.contacts.append((s, s + d, float(crng.uniform(30.0, 50.0)),
                           float(crng.uniform(-0.2, 0.15)), "tap"))


def _braking_contact(b: _Builder, crng: np.random.Generator, t0: float, T: float) -> None:
    b.contacts.append((t0, t0 + T, float(crng.uniform(45.0, 80.0)),
                       -float(crng.uniform(0.55, 0.75)), "braking"))


def _stop_in_glide(b: _Builder, tp: TrialParams, crng: np.random.Generator, recovery_end: float) -> None:
    """Replace the glide that ends the sprint (the last segment) by glide, braking contact,
    glide, ending at the same time (so the marker recording keeps its length)."""
    t_g, x_g, v_g = b.segs[-1][0], b.segs[-1][1], b.segs[-1][2]
    g_end = b.t
    b.segs.pop()
    b.t, b.x, b.v = t_g, x_g, v_g
    s0 = max(recovery_end, t_g) + float(crng.uniform(0.05, 0.2))
    T = min(float(crng.uniform(0.6, 1.2)), g_end - 0.05 - s0)
    if s0 > t_g:
        b.decel(s0 - t_g, GLIDE_DECEL)
    dv = -min(max(b.v, 0.0), tp.brake_decel * T)
    b.brake(T, dv)
    if b.v < 1e-9:  # at rest (up to the rounding of sin(2 pi))
        b.v = 0.0
    _braking_contact(b, crng, s0, T)
    if b.v > 0:
        b.decel(g_end - b.t, GLIDE_DECEL)
    else:
        b.still(g_end - b.t)


def build_timeline(
    pp: ParticipantParams,
    tp: TrialParams,
    rng: np.random.Generator,
    duration_s: float | None = None,
    *,
    taps: int = 0,
    stop: bool = False,
    contact_rng: np.random.Generator | None = None,
) -> Timeline:
    """Build the trial timeline.

    Parameters
    ----------
    pp, tp
        Participant and trial parameters.
    rng
        The ``cycles`` generator (push-to-push variation).
    duration_s
        None: one sprint (still, sprint, glide). Otherwise repeated sprints until at least
        this many seconds of marker frames are covered; the trial is cut at ``duration_s``.
    taps, stop
        Taps before each sprint (0-2) and a braking stop after it (module docstring).
    contact_rng
        Generator of the taps and stops (required when either is asked for).
    """
    if (taps or stop) and contact_rng is None:
        raise ValueError("taps and stop need contact_rng")
    crng = contact_rng
    b = _Builder()
    b.still(tp.still_s)
    still = tp.still_s
    sprint = 1
    if duration_s is None:
        if taps:
            _taps(b, crng, taps, b.t - still, still)  # type: ignore[arg-type]
        _sprint(b, pp, rng, sprint, tp.glide_s)
        end = b.t
        if stop:
            _stop_in_glide(b, tp, crng, b.phi[-1][0])  # type: ignore[arg-type]
            # the SmartWheel (which stops later) sees the chair slow down or stand
            if b.v > 0:
                b.decel(5.0, GLIDE_DECEL)
            else:
                b.still(5.0)
        else:
            # keep gliding past the end so that the SmartWheel (which stops later) sees motion
            b.decel(5.0, GLIDE_DECEL)
    else:
        while True:
            if taps:
                _taps(b, crng, taps, b.t - still, still)  # type: ignore[arg-type]
            _sprint(b, pp, rng, sprint, 0.5)
            if b.t >= duration_s + 5.0:
                break
            t_brake, T = b.t, max(b.v, 0.0) / tp.brake_decel
            b.decel(T, tp.brake_decel)
            if stop and T >= 0.2:
                _braking_contact(b, crng, t_brake, T)  # type: ignore[arg-type]
            b.still(0.5)
            dist = b.x
            T = max(2.0, dist / 2.0)
            b.seg(T, -dist / T, 0.0, 0.0, dist / _TWO_PI, _TWO_PI / T)
            b.x = 0.0  # exact: back on the start line
            b.still(1.0)
            still = 1.0
            sprint += 1
            if b.t >= duration_s + 5.0:
                break
        end = float(duration_s)
        b.still(5.0)
    segs = np.array(b.segs, dtype=np.float64)
    pushes = np.array(b.pushes, dtype=np.float64).reshape(-1, 5)
    phi = np.array(b.phi, dtype=np.float64)
    # drop duplicate breakpoints (np.interp needs non-decreasing t; keep the last value)
    keep = np.r_[np.diff(phi[:, 0]) > 0, True]
    phi = phi[keep]
    contacts = np.array([c[:4] for c in b.contacts], dtype=np.float64).reshape(-1, 4)
    return Timeline(
        seg_t0=segs[:, 0].copy(),
        seg_x0=segs[:, 1].copy(),
        seg_b1=segs[:, 2].copy(),
        seg_b2=segs[:, 3].copy(),
        seg_b3=segs[:, 4].copy(),
        seg_b4=segs[:, 5].copy(),
        seg_w=segs[:, 6].copy(),
        push_start_s=pushes[:, 0].copy(),
        push_end_s=pushes[:, 1].copy(),
        push_peak_n=pushes[:, 2].copy(),
        push_sprint=pushes[:, 3].astype(np.int64),
        push_in_sprint=pushes[:, 4].astype(np.int64),
        phi_t=phi[:, 0].copy(),
        phi_v=phi[:, 1].copy(),
        end_s=end,
        contact_start_s=contacts[:, 0].copy(),
        contact_end_s=contacts[:, 1].copy(),
        contact_peak_n=contacts[:, 2].copy(),
        contact_tangential=contacts[:, 3].copy(),
        contact_kind=tuple(c[4] for c in b.contacts),
    )
