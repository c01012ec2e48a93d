"""Stage 3: anatomical and wheelchair landmarks from the marker stream.

For every landmark the mapping names (its own marker label, or a rigid cluster carrying it)
the stage builds an (N, 3) trajectory in metres and a per-frame status:

``observed`` (0)
    the landmark's own marker is seen in that frame;
``reconstructed`` (1)
    rebuilt from a rigid cluster carrying it (see below), at least ``min_cluster_markers``
    cluster markers seen and the fit residual at most ``max_cluster_rms_m``;
``interpolated`` (2)
    inside an interior gap (bounded by valid frames on both sides) of at most
    ``max_gap_frames`` frames, filled by a cubic spline (SciPy ``CubicSpline``, not-a-knot,
    fitted on all valid frames of that landmark; linear when fewer than 4 valid frames), so
    straight lines and cubics are reproduced exactly;
``missing`` (3)
    anything else: NaN.

Cluster reconstruction
    The landmark's coordinates in the cluster frame are calibrated *in the trial*:
    :func:`~pipeline.kinematics.rigid.reference_from_frames` is applied to the cluster
    markers together with the landmark's own marker, over the frames where all of them are
    seen (at least ``calibration_min_frames``; the fitted local coordinates are averaged),
    and the cluster is then fitted (:func:`~pipeline.kinematics.rigid.fit_rigid`) in every
    frame where the landmark is missing. The *other* landmarks the cluster carries are rigid
    with it by definition, so their own markers join both steps where seen: a longer lever
    arm than a small plate (e.g. the far wheel centre rebuilt from a chair plate *and* the
    near wheel centre; the medial epicondyle from the arm plate *and* the lateral
    epicondyle). If the landmark is never seen with the cluster often enough, the mapping's
    static calibration (``reference`` + ``calibration``, e.g. from a static trial) is used
    when present; otherwise that cluster cannot rebuild it (a note is kept). Clusters are
    tried in mapping order; a later one only fills frames an earlier one left empty.

Left-side trials
    ``trial.info.side == "left"``: after reconstruction and interpolation every landmark is
    mirrored through the wheelchair's median plane and the trial is processed as a right one.
    The plane passes through the midpoint of the rear wheel centres and its normal is the
    unit vector from the left to the right wheel centre, per frame where both centres are
    available; in the other frames the trial-median normal and midpoint are used. Without
    wheel centres the rear wheelchair markers (``wheelchair_rear_left/right``) define the
    plane the same way. After mirroring the left/right names of ``wheel_centre_*`` and
    ``wheelchair_rear_*`` swap (the mirrored left wheel centre is the new right one).
    Shoulder angles do not depend on where the plane is (any reflection applied to every
    landmark of a frame gives the same joint angles); only the QC positions do.

Low-pass filter (optional, ``lowpass_hz``)
    Applied last (after mirroring) with :func:`pipeline.filters.lowpass`: zero-lag
    Butterworth, each finite run filtered separately; runs too short for the filter's
    padding are left unfiltered. Statuses are not changed.

Examples
--------
>>> import numpy as np
>>> from pipeline.io.trial import MarkerStream, Trial, TrialInfo
>>> from pipeline.mapping import MarkerMapping
>>> pos = np.zeros((3, 2, 3)); pos[:, 1, 1] = 0.3; pos[1, 0] = np.nan
>>> ms = MarkerStream(("C7", "T12"), pos, np.arange(3), np.arange(3) * 8_333_333,
...                   np.arange(3), 120.0)
>>> lm = run(Trial(TrialInfo("P1"), ms), MarkerMapping({"c7": "C7", "t12": "T12"}))
>>> lm.names, lm.status[:, 0].tolist(), float(lm.get("c7")[1, 1])
(('c7', 't12'), [0, 2, 0], 0.0)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import pyarrow as pa
from scipy.interpolate import CubicSpline

from pipeline.errors import DataQualityError, ShapeError
from pipeline.filters import finite_runs, lowpass
from pipeline.io.trial import Trial
from pipeline.kinematics.frames import median_plane, mirror
from pipeline.kinematics.rigid import fit_rigid, reference_from_frames, transform_points
from pipeline.mapping import LANDMARKS, Cluster, MarkerMapping

__all__ = [
    "MISSING",
    "OBSERVED",
    "INTERPOLATED",
    "PARAMETER_DOCS",
    "RECONSTRUCTED",
    "STATUS",
    "LandmarkParams",
    "Landmarks",
    "run",
]

#: Landmark statuses; the code of a status is its index (a frame's worst status = max code).
STATUS = ("observed", "reconstructed", "interpolated", "missing")
OBSERVED, RECONSTRUCTED, INTERPOLATED, MISSING = 0, 1, 2, 3

#: Absolute coordinate above which marker data cannot be metres in a lab (m).
MAX_ABS_COORDINATE_M = 100.0
#: Largest plausible distance (m) between landmarks of one body chain / within a cluster;
#: larger medians suggest millimetres or centimetres declared as metres.
MAX_SEGMENT_DISTANCE_M = 2.0
#: Landmark pairs whose (median) distance must stay below MAX_SEGMENT_DISTANCE_M.
_SEGMENT_PAIRS = (
    ("c7", "t12"),
    ("c7", "acromion"),
    ("acromion", "lateral_epicondyle"),
    ("lateral_epicondyle", "medial_epicondyle"),
    ("lateral_epicondyle", "ulnar_styloid"),
    ("wheel_centre_left", "wheel_centre_right"),
    ("wheelchair_rear_left", "wheelchair_rear_right"),
)
_SWAP = {
    "wheel_centre_left": "wheel_centre_right",
    "wheel_centre_right": "wheel_centre_left",
    "wheelchair_rear_left": "wheelchair_rear_right",
    "wheelchair_rear_right": "wheelchair_rear_left",
}
_META_KEY = b"ttpipe"


@dataclass(frozen=True)
class LandmarkParams:
    """Parameters of the landmarks stage (config section ``[landmarks]``).

    Attributes
    ----------
    max_gap_frames
        Longest interior gap (frames) filled by cubic-spline interpolation; 0 disables. Default 10
        (83 ms at 120 Hz).
    lowpass_hz
        Cutoff (Hz) of the optional Butterworth low-pass; ``None`` (default) disables it.
    lowpass_order
        Order of the single-pass Butterworth design (default 4). It is applied as a zero-lag
        forward-backward filter (``sosfiltfilt``), so the effective order is twice this.
    min_cluster_markers
        Minimum number of visible cluster markers for a cluster fit (default 3, at least 3).
    max_cluster_rms_m
        Cluster fits whose RMS marker residual (m) is larger are rejected (default 0.01 m).
    calibration_min_frames
        Minimum number of frames where a landmark and its cluster are both seen to calibrate
        the landmark in the cluster frame from the trial itself (default 10).
    """

    max_gap_frames: int = 10
    lowpass_hz: float | None = None
    lowpass_order: int = 4
    min_cluster_markers: int = 3
    max_cluster_rms_m: float = 0.01
    calibration_min_frames: int = 10


#: One-line documentation of every :class:`LandmarkParams` field, with its unit.
PARAMETER_DOCS: dict[str, str] = {
    "max_gap_frames": "longest interior gap filled by cubic-spline interpolation (frames; 0 = off)",
    "lowpass_hz": "cutoff of the optional zero-lag Butterworth low-pass (Hz; null = off)",
    "lowpass_order": "order of the Butterworth design, doubled by forward-backward filtering (-)",
    "min_cluster_markers": "minimum visible cluster markers for a rigid cluster fit (markers, >= 3)",
    "max_cluster_rms_m": "reject cluster fits whose RMS marker residual exceeds this (m)",
    "calibration_min_frames": "minimum frames with landmark and cluster both seen to calibrate "
    "the landmark in the cluster frame (frames)",
}
assert set(PARAMETER_DOCS) == {f.name for f in fields(LandmarkParams)}


@dataclass(frozen=True, eq=False)
class Landmarks:
    """Landmark trajectories of one trial (output of the landmarks stage).

    Attributes
    ----------
    names
        Canonical landmark names (L), see :data:`pipeline.mapping.LANDMARKS`.
    positions
        (N, L, 3) float64 positions (m): laboratory frame, mirrored through the wheelchair
        median plane (and names swapped) when ``mirrored``; NaN where missing.
    status
        (N, L) int8 status codes, indices into :data:`STATUS`.
    frame
        (N,) int64 marker frame numbers.
    time_s
        (N,) float64 marker device time from the first frame (s).
    side
        The recorded side (``"left"`` or ``"right"``).
    mirrored
        True if the positions were mirrored to the right side.
    source
        File the trial came from (for error messages of later stages).
    """

    names: tuple[str, ...]
    positions: np.ndarray
    status: np.ndarray
    frame: np.ndarray
    time_s: np.ndarray
    side: str = "right"
    mirrored: bool = False
    source: str = "<memory>"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        pos = np.ascontiguousarray(self.positions, dtype=np.float64)
        n = pos.shape[0] if pos.ndim == 3 else -1
        if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
            raise ShapeError(f"positions must be (N, {len(names)}, 3), got {pos.shape}")
        st = np.ascontiguousarray(self.status, dtype=np.int8)
        if st.shape != (n, len(names)):
            raise ShapeError(f"status must be ({n}, {len(names)}), got {st.shape}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "status", st)
        for name, dt in (("frame", np.int64), ("time_s", np.float64)):
            arr = np.ascontiguousarray(getattr(self, name), dtype=dt)
            if arr.shape != (n,):
                raise ShapeError(f"{name} must be ({n},), got {arr.shape}")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "mirrored", bool(self.mirrored))
        object.__setattr__(self, "notes", tuple(str(x) for x in self.notes))

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    def index(self, name: str) -> int:
        """Column of landmark ``name`` (``KeyError`` naming it if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(name) from None

    def get(self, name: str) -> np.ndarray:
        """(N, 3) positions (m) of one landmark; all-NaN if the stage did not produce it."""
        if name not in self.names:
            return np.full((self.n_frames, 3), np.nan)
        return self.positions[:, self.index(name), :]

    def status_of(self, name: str) -> np.ndarray:
        """(N,) int8 status codes of one landmark (``MISSING`` if absent)."""
        if name not in self.names:
            return np.full(self.n_frames, MISSING, dtype=np.int8)
        return self.status[:, self.index(name)]

    def worst_status(self, names: tuple[str, ...] | list[str]) -> np.ndarray:
        """(N,) int8: per frame, the worst (largest) status code among ``names``."""
        out = np.zeros(self.n_frames, dtype=np.int8)
        for name in names:
            np.maximum(out, self.status_of(name), out=out)
        return out

    def fractions(self) -> dict[str, dict[str, float]]:
        """Per landmark, the fraction of frames in each status (0 for an empty trial)."""
        n = max(self.n_frames, 1)
        out: dict[str, dict[str, float]] = {}
        for j, name in enumerate(self.names):
            counts = np.bincount(self.status[:, j].astype(np.int64), minlength=len(STATUS))
            out[name] = {s: float(counts[k]) / n for k, s in enumerate(STATUS)}
        return out

    # -- Arrow ----------------------------------------------------------------------------
    def to_table(self) -> pa.Table:
        """Long table, one row per frame x landmark (frame-major), without the id columns.

        Columns ``frame, time_s, landmark, x_m, y_m, z_m, status`` (see
        schemas/tables/landmarks.json; the runner prepends participant, session, trial,
        sprint, side). Scalars (names order, side, mirrored, source, notes) are JSON in the
        schema metadata under ``ttpipe``.
        """
        n, nl = self.n_frames, len(self.names)
        flat = self.positions.reshape(n * nl, 3)
        status_names = np.array(STATUS, dtype=object)[self.status.reshape(-1).astype(np.intp)]
        meta = {
            "stage": "landmarks",
            "names": list(self.names),
            "side": self.side,
            "mirrored": self.mirrored,
            "source": self.source,
            "notes": list(self.notes),
        }
        schema = pa.schema(
            [
                pa.field("frame", pa.int64(), nullable=False),
                pa.field("time_s", pa.float64(), nullable=False),
                pa.field("landmark", pa.string(), nullable=False),
                pa.field("x_m", pa.float64()),
                pa.field("y_m", pa.float64()),
                pa.field("z_m", pa.float64()),
                pa.field("status", pa.string(), nullable=False),
            ],
            metadata={_META_KEY: json.dumps(meta).encode()},
        )
        return pa.table(
            [
                pa.array(np.repeat(self.frame, nl), pa.int64()),
                pa.array(np.repeat(self.time_s, nl), pa.float64()),
                pa.array(np.tile(np.array(self.names, dtype=object), n), pa.string()),
                pa.array(flat[:, 0], pa.float64()),
                pa.array(flat[:, 1], pa.float64()),
                pa.array(flat[:, 2], pa.float64()),
                pa.array(status_names, pa.string()),
            ],
            schema=schema,
        )

    @classmethod
    def from_table(cls, table: pa.Table) -> Landmarks:
        """Inverse of :meth:`to_table` (extra columns such as the id columns are ignored)."""
        meta = _read_meta(table, "landmarks")
        names = tuple(meta["names"])
        nl = len(names)
        lidx = _codes(table.column("landmark"), names, "landmark")
        frame = table.column("frame").to_numpy().astype(np.int64)
        if nl == 0 or len(frame) % nl:
            raise ShapeError(f"landmarks table has {len(frame)} rows, not a multiple of {nl}")
        # rows are written frame-major; restore that order if a reader changed it
        n = len(frame) // nl
        if np.array_equal(lidx, np.tile(np.arange(nl), n)):
            order = np.arange(len(frame))
        else:
            order = np.lexsort((lidx, frame))
        xyz = np.stack(
            [table.column(c).to_numpy(zero_copy_only=False).astype(np.float64) for c in
             ("x_m", "y_m", "z_m")],
            axis=1,
        )[order]
        codes = _codes(table.column("status"), STATUS, "status")[order].astype(np.int8)
        t = table.column("time_s").to_numpy().astype(np.float64)[order]
        return cls(
            names=names,
            positions=xyz.reshape(n, nl, 3),
            status=codes.reshape(n, nl),
            frame=frame[order].reshape(n, nl)[:, 0] if n else np.zeros(0, np.int64),
            time_s=t.reshape(n, nl)[:, 0] if n else np.zeros(0),
            side=meta["side"],
            mirrored=meta["mirrored"],
            source=meta.get("source", "<memory>"),
            notes=tuple(meta.get("notes", ())),
        )


def _codes(column: pa.ChunkedArray, values: tuple[str, ...], what: str) -> np.ndarray:
    """Indices of a string column's values in ``values`` (vectorised)."""
    strings = np.asarray(column.to_numpy(zero_copy_only=False), dtype=str)
    uniq, inverse = np.unique(strings, return_inverse=True)
    lookup = {v: i for i, v in enumerate(values)}
    unknown = [u for u in uniq.tolist() if u not in lookup]
    if unknown:
        raise ShapeError(f"landmarks table has an unknown {what} {unknown[0]!r}")
    return np.array([lookup[u] for u in uniq.tolist()], dtype=np.int64)[inverse]


def _read_meta(table: pa.Table, stage: str) -> dict[str, Any]:
    raw = (table.schema.metadata or {}).get(_META_KEY)
    if raw is None:
        raise ShapeError(f"{stage} table lacks its 'ttpipe' schema metadata")
    meta = json.loads(raw)
    if meta.get("stage") != stage:
        raise ShapeError(f"table is a {meta.get('stage')!r} table, not {stage!r}")
    return meta


# -- the stage ----------------------------------------------------------------------------
def _check_markers(trial: Trial, mapping: MarkerMapping) -> None:
    ms, file = trial.markers, trial.source
    pos = ms.positions
    finite = np.isfinite(pos)
    if ms.n_frames == 0 or not finite.any():
        raise DataQualityError(file, "/markers", "every marker position is NaN (nothing was tracked)")
    with np.errstate(invalid="ignore"):
        absmax = np.nanmax(np.where(finite, np.abs(pos), np.nan), axis=(0, 2), initial=0.0)
    bad = np.flatnonzero(absmax > MAX_ABS_COORDINATE_M)
    if bad.size:
        j = int(bad[0])
        raise DataQualityError(
            file,
            ms.labels[j],
            f"coordinate of {absmax[j]:.4g} m exceeds {MAX_ABS_COORDINATE_M:g} m "
            "(millimetres declared as metres?)",
        )

    def median_distance(a: str, b: str) -> float:
        d = np.linalg.norm(ms.get(a) - ms.get(b), axis=1)
        d = d[np.isfinite(d)]
        return float(np.median(d)) if d.size else float("nan")

    labels = set(ms.labels)
    pairs = [
        (mapping.label(a), mapping.label(b), f"{a}-{b}")
        for a, b in _SEGMENT_PAIRS
        if mapping.label(a) in labels and mapping.label(b) in labels
    ]
    for c in mapping.clusters:
        present = [m for m in c.markers if m in labels]
        pairs += [(present[0], m, f"cluster {c.name}") for m in present[1:]]
    for a, b, what in pairs:
        d = median_distance(a, b)
        if d > MAX_SEGMENT_DISTANCE_M:
            raise DataQualityError(
                file,
                b,
                f"{what} distance ({a} to {b}) is {d:.4g} m, more than "
                f"{MAX_SEGMENT_DISTANCE_M:g} m (millimetres or centimetres declared as metres?)",
            )


def _observed(trial: Trial, labels: tuple[str, ...]) -> np.ndarray:
    """(N, K, 3) positions of ``labels`` (NaN columns for labels not in the recording)."""
    ms = trial.markers
    out = np.full((ms.n_frames, len(labels), 3), np.nan)
    for k, label in enumerate(labels):
        if label in ms.labels:
            out[:, k] = ms.get(label)
    return out


def _place(
    ref: np.ndarray, obs: np.ndarray, local: np.ndarray, need: np.ndarray, params: LandmarkParams
) -> np.ndarray:
    """(N, 3) ``local`` (cluster coordinates) placed by per-frame rigid fits of ``ref`` on
    ``obs`` in the frames ``need``; NaN elsewhere, with too few markers or too large an RMS
    residual."""
    out = np.full((obs.shape[0], 3), np.nan)
    if not need.any():
        return out
    rot, trans, rms = fit_rigid(ref, obs[need], min_markers=params.min_cluster_markers)
    with np.errstate(invalid="ignore"):
        bad = ~(rms <= params.max_cluster_rms_m)
    placed = transform_points(rot, trans, local[None])[:, 0]
    placed[bad] = np.nan
    out[need] = placed
    return out


def _reconstruct(
    trial: Trial,
    mapping: MarkerMapping,
    cluster: Cluster,
    landmark: str,
    params: LandmarkParams,
    need: np.ndarray,
) -> np.ndarray | None:
    """(N, 3) ``landmark`` rebuilt from ``cluster`` in the frames ``need`` (NaN elsewhere and
    where no valid fit), or None if the cluster cannot carry it.

    The other landmarks the cluster carries are rigid with it by definition: their own
    markers, where seen, join the fit (a longer lever arm than a small plate, e.g. the far
    wheel centre rebuilt from a chair plate *and* the near wheel centre).
    """
    labels = set(trial.markers.labels)
    own = mapping.label(landmark)
    partners = tuple(
        (lm, mapping.label(lm))
        for lm in cluster.landmarks
        if lm != landmark and mapping.label(lm) in labels
    )
    if own in labels:  # calibration from the trial itself
        attempts = [tuple(lab for _, lab in partners), ()] if partners else [()]
        for extra in attempts:
            obs = _observed(trial, cluster.markers + extra + (own,))
            cols = np.isfinite(obs).all(axis=2).any(axis=0)
            if not cols[-1] or cols[:-1].sum() < params.min_cluster_markers:
                continue
            ref = np.full(obs.shape[1:], np.nan)
            ref[cols] = reference_from_frames(
                obs[:, cols], min_frames=max(params.calibration_min_frames, 1)
            )
            if not np.isfinite(ref[cols]).all():
                continue
            return _place(ref[:-1], obs[:, :-1], ref[-1], need, params)
    if landmark in cluster.calibration and cluster.reference:  # static calibration
        stored = tuple((lm, lab) for lm, lab in partners if lm in cluster.calibration)
        ref = np.array(
            [cluster.reference[m] for m in cluster.markers]
            + [cluster.calibration[lm] for lm, _ in stored],
            dtype=np.float64,
        ).reshape(-1, 3)
        obs = _observed(trial, cluster.markers + tuple(lab for _, lab in stored))
        local = np.asarray(cluster.calibration[landmark], dtype=np.float64)
        return _place(ref, obs, local, need, params)
    return None


def _interpolate(xyz: np.ndarray, status: np.ndarray, max_gap: int) -> None:
    """Fill interior gaps of at most ``max_gap`` frames in place (cubic spline)."""
    valid = np.isfinite(xyz).all(axis=1)
    if max_gap <= 0 or valid.sum() < 2:
        return
    gaps = finite_runs(~valid)
    n = len(valid)
    fill = np.zeros(n, dtype=bool)
    for start, stop in gaps:
        if start > 0 and stop < n and stop - start <= max_gap:
            fill[start:stop] = True
    if not fill.any():
        return
    idx = np.flatnonzero(valid).astype(np.float64)
    at = np.flatnonzero(fill).astype(np.float64)
    if idx.size >= 4:
        xyz[fill] = CubicSpline(idx, xyz[valid], axis=0, bc_type="not-a-knot")(at)
    else:
        xyz[fill] = np.stack([np.interp(at, idx, xyz[valid, c]) for c in range(3)], axis=1)
    status[fill] = INTERPOLATED


def _median_plane(
    positions: np.ndarray, names: tuple[str, ...], file: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame point (N, 3) and unit normal (N, 3) of the wheelchair median plane."""
    for left, right in (
        ("wheel_centre_left", "wheel_centre_right"),
        ("wheelchair_rear_left", "wheelchair_rear_right"),
    ):
        if left not in names or right not in names:
            continue
        point, normal = median_plane(
            positions[:, names.index(left)], positions[:, names.index(right)]
        )
        ok = np.isfinite(normal).all(axis=1) & np.isfinite(point).all(axis=1)
        if not ok.any():
            continue
        med_n = np.median(normal[ok], axis=0)
        normal[~ok] = med_n / np.linalg.norm(med_n)
        point[~ok] = np.median(point[ok], axis=0)
        return point, normal
    raise DataQualityError(
        file,
        "wheel_centre_left/wheel_centre_right",
        "left-side trial cannot be mirrored: neither the rear wheel centres nor the rear "
        "wheelchair markers are available in any frame",
    )


def mirror_landmarks(
    positions: np.ndarray, status: np.ndarray, names: tuple[str, ...], file: str = "<memory>"
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Mirror (N, L, 3) positions through the per-frame wheelchair median plane, swap names.

    Returns the mirrored positions, the status array with the swapped columns, and the names
    in canonical order, ``*_left`` and ``*_right`` wheelchair landmarks renamed to each other.
    """
    point, normal = _median_plane(positions, names, file)
    mirrored = mirror(positions, point, normal)
    swapped = [_SWAP.get(n, n) for n in names]
    order = sorted(range(len(names)), key=lambda j: LANDMARKS.index(swapped[j]))
    return mirrored[:, order], status[:, order], tuple(swapped[j] for j in order)


def run(
    trial: Trial, mapping: MarkerMapping, params: LandmarkParams = LandmarkParams()
) -> Landmarks:
    """Build landmark trajectories (m) with statuses from a trial's markers.

    Parameters
    ----------
    trial
        The trial (markers in metres, lab frame; ``trial.info.side`` decides mirroring).
    mapping
        Marker mapping: landmark labels and rigid clusters.
    params
        Stage parameters (:class:`LandmarkParams`).

    Returns
    -------
    Landmarks
        Every landmark the mapping names or its clusters carry, in canonical order. A
        landmark never seen and not reconstructable is all ``missing`` (the frames stage
        reports it).

    Raises
    ------
    DataQualityError
        All markers NaN; a coordinate above 100 m; a body segment or cluster longer than 2 m
        (units error); a left trial without any wheel centre or rear wheelchair marker pair.
    ConfigError
        Bad low-pass settings.
    """
    _check_markers(trial, mapping)
    ms = trial.markers
    n = ms.n_frames
    wanted = set(mapping.landmarks)
    for c in mapping.clusters:
        wanted.update(c.landmarks)
    names = tuple(lm for lm in LANDMARKS if lm in wanted)
    positions = np.full((n, len(names), 3), np.nan)
    status = np.full((n, len(names)), MISSING, dtype=np.int8)
    notes: list[str] = []
    for j, name in enumerate(names):
        label = mapping.label(name)
        own = ms.get(label) if label is not None and label in ms.labels else np.full((n, 3), np.nan)
        seen = np.isfinite(own).all(axis=1)
        own_seen = np.where(seen[:, None], own, np.nan)
        xyz = own_seen.copy()
        st = np.where(seen, OBSERVED, MISSING).astype(np.int8)
        for cluster in mapping.clusters_for(name):
            if (st != MISSING).all():
                break
            rec = _reconstruct(trial, mapping, cluster, name, params, st == MISSING)
            if rec is None:
                notes.append(f"{name}: cluster {cluster.name} could not be calibrated")
                continue
            fill = (st == MISSING) & np.isfinite(rec).all(axis=1)
            xyz[fill] = rec[fill]
            st[fill] = RECONSTRUCTED
        _interpolate(xyz, st, params.max_gap_frames)
        positions[:, j] = xyz
        status[:, j] = st
    mirrored = trial.info.side == "left"
    if mirrored:
        positions, status, names = mirror_landmarks(positions, status, names, trial.source)
    if params.lowpass_hz is not None:
        for j in range(len(names)):  # per landmark: each has its own NaN runs
            positions[:, j] = lowpass(
                positions[:, j], ms.rate_hz, params.lowpass_hz, params.lowpass_order
            )
    return Landmarks(
        names=names,
        positions=positions,
        status=status,
        frame=ms.frame,
        time_s=ms.time_s(),
        side=trial.info.side,
        mirrored=mirrored,
        source=trial.source,
        notes=tuple(notes),
    )
