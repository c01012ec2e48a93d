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
"""

from __future__ import annotations

from dataclasses import dataclass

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


def build_timeline(
    pp: ParticipantParams,
    tp: TrialParams,
    rng: np.random.Generator,
    duration_s: float | None = None,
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
    """
    b = _Builder()
    b.still(tp.still_s)
    sprint = 1
    if duration_s is None:
        _sprint(b, pp, rng, sprint, tp.glide_s)
        end = b.t
        # keep gliding past the end so that the SmartWheel (which stops later) sees motion
        b.decel(5.0, GLIDE_DECEL)
    else:
        while True:
            _sprint(b, pp, rng, sprint, 0.5)
            if b.t >= duration_s + 5.0:
                break
            b.decel(max(b.v, 0.0) / tp.brake_decel, tp.brake_decel)
            b.still(0.5)
            dist = b.x
            T = max(2.0, dist / 2.0)
            b.seg(T, -dist / T, 0.0, 0.0, dist / _TWO_PI, _TWO_PI / T)
            b.x = 0.0  # exact: back on the start line
            b.still(1.0)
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
    )
