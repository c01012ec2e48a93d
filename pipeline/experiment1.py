"""Experiment 1 of the paper: humeral rotation with the arm at the side (gimbal lock), Fig. 3.

Reproduces the supplementary code of Chénier et al.: a pure internal-external rotation from
-100° to 99° (200 samples) at 0° plane and 0° elevation, (a) exactly and (b) with uniform
±1° noise on the three reference angles (``np.random.seed(0)`` then
``2 * (np.random.rand(200, 3) - 0.5)``; we draw the same numbers from
``np.random.RandomState(0)`` so the global NumPy state is left alone).

As in the paper, the rotation matrices are ``Rotation.from_euler("YXY", paper_tt_to_yxy(ref))``
where the reference's column 1 is used *directly* as θ2 (the paper's code does not negate
it). With noise, half the samples therefore have θ2 > 0, i.e. an ISB elevation of
``|θ2|`` in the plane turned by 180°: we compare the TT elevation with
``|reference column 1|`` and the TT internal rotation with reference column 2 (both exact,
whatever the branch, since θ1 + θ3 is branch-invariant modulo 360°).

"Euler YXY" is what SciPy's ``as_euler("YXY")`` gives, as in the paper's figure (SciPy sets θ3
to 0 in gimbal lock and warns; the warning is caught and reported, never shown). Our own
:func:`pipeline.kinematics.yxy_angles` returns NaN for θ1 and θ3 there instead.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import ConfigError
from pipeline.io.tables import atomic_file
from pipeline.kinematics.angles import tt_angles, wrap_deg, yxy_angles

__all__ = [
    "PANELS",
    "Panel",
    "paper_reference_angles",
    "run_experiment1",
    "simulate_panel",
    "write_outputs",
]

#: (panel key, noise?, figure title)
PANELS: tuple[tuple[str, bool, str], ...] = (
    ("a_exact", False, "(a) Simulation in pure 0° elevation"),
    ("b_noise", True, "(b) 0° elevation plus ±1° noise on every reference angle"),
)
N_SAMPLES = 200


@dataclass(frozen=True)
class Panel:
    """One panel of Fig. 3; every array is (200, 3) in degrees.

    Attributes
    ----------
    reference
        The paper's reference angles (plane, θ2 used as "elevation", internal rotation).
    scipy_yxy
        SciPy ``as_euler("YXY")`` (θ1, θ2 >= 0, θ3), as plotted in the paper.
    yxy
        Ours, ISB branch (θ1, θ2 <= 0, θ3), NaN θ1/θ3 in gimbal lock.
    tt
        Ours, Tilt-and-Torsion (plane, elevation, internal rotation).
    scipy_warned
        Whether SciPy emitted its gimbal-lock warning.
    """

    key: str
    noise: bool
    title: str
    reference: np.ndarray
    scipy_yxy: np.ndarray
    yxy: np.ndarray
    tt: np.ndarray
    scipy_warned: bool

    @property
    def tt_elevation_error_deg(self) -> float:
        """Max |TT elevation - |reference θ2||, deg."""
        return float(np.max(np.abs(self.tt[:, 1] - np.abs(self.reference[:, 1]))))

    @property
    def tt_rotation_error_deg(self) -> float:
        """Max |TT internal rotation - reference rotation| (wrapped), deg."""
        return float(np.max(np.abs(wrap_deg(self.tt[:, 2] - self.reference[:, 2]))))

    @property
    def yxy_theta3_error_deg(self) -> float:
        """Max |Euler θ3 - reference rotation| (wrapped), deg, with SciPy's θ3 as plotted.

        (a): SciPy sets θ3 = 0 in gimbal lock, so the error is the full rotation (100°).
        (b): no gimbal lock is detected, but wherever the paper's reference θ2 is negative
        SciPy's θ2 >= 0 branch gives θ1 ≈ ±180° and θ3 = rotation ± 180° (up to 180° error);
        on the reference's own branch θ3 would still be off by the plane noise (< 1°).
        """
        theta3 = self.scipy_yxy[:, 2]
        return float(np.max(np.abs(wrap_deg(theta3 - self.reference[:, 2]))))


def paper_reference_angles(add_noise: bool) -> np.ndarray:
    """The paper's reference angles (200, 3), deg: plane 0, θ2 0, rotation -100..99 (+ noise)."""
    ref = np.empty((N_SAMPLES, 3))
    ref[:, 0] = 0.0
    ref[:, 1] = 0.0
    ref[:, 2] = np.arange(-100, 100)
    if add_noise:
        ref += 2 * (np.random.RandomState(0).rand(N_SAMPLES, 3) - 0.5)
    return ref


def _paper_tt_to_yxy(tt: np.ndarray) -> np.ndarray:
    """The supplementary code's tt_to_yxy (column 1 kept as θ2, wrap to [-180, 180))."""
    yxy = tt.copy()
    yxy[:, 2] -= yxy[:, 0]
    return np.mod(yxy + 180, 360) - 180


def simulate_panel(key: str, noise: bool, title: str) -> Panel:
    """Build the rotations the paper's way and extract SciPy YXY, our YXY and our TT."""
    from scipy.spatial.transform import Rotation

    ref = paper_reference_angles(noise)
    rotations = Rotation.from_euler("YXY", _paper_tt_to_yxy(ref), degrees=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scipy_yxy = rotations.as_euler("YXY", degrees=True)
    warned = any("imbal" in str(w.message) for w in caught)
    R = rotations.as_matrix()
    return Panel(key, noise, title, ref, scipy_yxy, yxy_angles(R), tt_angles(R), warned)


def run_experiment1() -> list[Panel]:
    """Both panels of Fig. 3."""
    return [simulate_panel(*p) for p in PANELS]


def _table(panels: list[Panel]):
    import pyarrow as pa

    cols: dict[str, list[np.ndarray]] = {}
    names = {
        "reference": ("ref_plane_deg", "ref_theta2_deg", "ref_rotation_deg"),
        "scipy_yxy": ("scipy_yxy_theta1_deg", "scipy_yxy_theta2_deg", "scipy_yxy_theta3_deg"),
        "yxy": ("yxy_theta1_deg", "yxy_theta2_deg", "yxy_theta3_deg"),
        "tt": ("tt_plane_deg", "tt_elevation_deg", "tt_rotation_deg"),
    }
    for p in panels:
        cols.setdefault("panel", []).append(np.full(N_SAMPLES, p.key, dtype=object))
        cols.setdefault("sample", []).append(np.arange(N_SAMPLES, dtype=np.int32))
        for attr, triple in names.items():
            values = getattr(p, attr)
            for j, name in enumerate(triple):
                cols.setdefault(name, []).append(values[:, j])
    arrays = {
        "panel": pa.array(np.concatenate(cols.pop("panel")).tolist(), pa.string()),
        "sample": pa.array(np.concatenate(cols.pop("sample")), pa.int32()),
    }
    for name, parts in cols.items():
        arrays[name] = pa.array(np.concatenate(parts), pa.float64())  # NaN kept as NaN
    meta = {
        "description": "ttpipe Experiment 1 (Chénier et al. Fig. 3): one row per sample and "
        "panel; angles in degrees; ref_theta2_deg is the paper's column 1 used directly as "
        "YXY theta2; yxy_* are ISB-branch (theta2 <= 0) with NaN theta1/theta3 in gimbal lock",
        "errors": {
            p.key: {
                "tt_elevation_max_abs_error_deg": p.tt_elevation_error_deg,
                "tt_rotation_max_abs_error_deg": p.tt_rotation_error_deg,
                "scipy_yxy_theta3_max_abs_error_deg": p.yxy_theta3_error_deg,
                "scipy_gimbal_lock_warning": p.scipy_warned,
            }
            for p in panels
        },
    }
    table = pa.table(arrays)
    return table.replace_schema_metadata({"ttpipe": json.dumps(meta)})


def _plot(panel: Panel, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 4.2))
    FigureCanvasAgg(fig)
    series = (
        (panel.reference, "Reference angles"),
        (panel.scipy_yxy, "Euler YXY (SciPy)"),
        (panel.tt, "Tilt-and-Torsion"),
    )
    for i, (angles, title) in enumerate(series):
        ax = fig.add_subplot(1, 3, i + 1)
        ax.plot(angles[:, 0], "ro-", markevery=(0, 15), label="Plane of elevation")
        ax.plot(angles[:, 1], "g^-", markevery=(5, 15), label="Elevation")
        ax.plot(angles[:, 2], "bd-", markevery=(10, 15), label="Internal rotation")
        ax.axis((0, 200, -200, 200))
        ax.set_title(title)
        ax.set_xlabel("Sample")
        if i == 0:
            ax.set_ylabel("Angle (deg)")
            ax.legend(loc="upper left", fontsize="small")
        if i == 2 and np.isnan(angles[:, 0]).any():
            ax.text(100, -185, "plane of elevation undefined (NaN)", ha="center", fontsize=8)
    fig.suptitle(panel.title)
    fig.tight_layout()
    with atomic_file(path) as fh:
        fig.savefig(fh, format="png", dpi=100)


def write_outputs(out_dir: str | os.PathLike[str], panels: list[Panel]) -> dict[str, Path]:
    """Write ``fig3a_exact.png``, ``fig3b_noise.png`` and ``experiment1.parquet`` in ``out_dir``.

    The Parquet table is wide: ``panel`` ("a_exact" | "b_noise"), ``sample`` (0..199), then
    ``ref_*``, ``scipy_yxy_*``, ``yxy_*`` and ``tt_*`` angle columns in degrees (see the
    module docstring); the schema metadata key ``ttpipe`` holds JSON with the errors. Every
    file is written to a temporary file first and moved into place (``os.replace``).
    """
    import pyarrow.parquet as pq

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for p in panels:
        paths[p.key] = out / f"fig3{p.key}.png"  # fig3a_exact.png, fig3b_noise.png
        _plot(p, paths[p.key])
    paths["table"] = out / "experiment1.parquet"
    table = _table(panels)
    with atomic_file(paths["table"]) as fh:
        pq.write_table(table, fh)
    return paths
