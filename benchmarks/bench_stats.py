"""The statistics stage's queries: pyarrow.compute (what the stage uses) against DuckDB.

Run: ``.venv/bin/python -m benchmarks.bench_stats [--repeat 30]``.

The relational steps of :mod:`pipeline.stages.stats` are written as group-bys; this measures
the two libraries the issue allows for them, side by side, at the sizes where they run:

- per trial: ``phase_stats`` of one simulated trial of 4 s (480 frames, 2 methods) and of
  60 s (7200 frames), i.e. min/mean/max/count per cycle, phase, method and angle joined with
  the cycles table;
- per participant: ``participant_stats`` over one participant's 4 trials;
- per cohort: ``cohort_stats`` (Table 2) over 25 participants.

DuckDB runs the same SQL the functions' docstrings give, on one in-memory connection
(threads = 1), reading the Arrow tables in place. Prints the median time of each, the ratio
and the largest difference between the two results (same rows, same order).
"""

from __future__ import annotations

import argparse

import numpy as np
import pyarrow as pa

from benchmarks.timing import median_s

PHASE_STATS_SQL = """
WITH frames AS (
  UNPIVOT (SELECT cycle, phase, method, plane_of_elevation_deg AS plane_of_elevation,
                  elevation_deg AS elevation, internal_rotation_deg AS internal_rotation
           FROM angles WHERE cycle IS NOT NULL)
  ON plane_of_elevation, elevation, internal_rotation INTO NAME angle VALUE value_deg
)
SELECT cycle, phase, method, angle,
       min(nullif(value_deg, 'NaN')) AS min_deg, avg(nullif(value_deg, 'NaN')) AS mean_deg,
       max(nullif(value_deg, 'NaN')) AS max_deg,
       max(nullif(value_deg, 'NaN')) - min(nullif(value_deg, 'NaN')) AS range_deg,
       count(nullif(value_deg, 'NaN')) AS n_frames,
       any_value(duration_s) AS duration_s, any_value(included) AS included
FROM frames JOIN cycles USING (cycle, phase)
GROUP BY cycle, phase, method, angle
ORDER BY cycle, phase = 'recovery', method = 'tt',
         list_position(['plane_of_elevation', 'elevation', 'internal_rotation'], angle)
"""

PARTICIPANT_SQL = """
WITH cycles AS (
  UNPIVOT (SELECT participant, phase, method, angle, min_deg AS "min", mean_deg AS "mean",
                  max_deg AS "max", range_deg AS "range" FROM phase_stats WHERE included)
  ON "min", "mean", "max", "range" INTO NAME statistic VALUE value_deg
)
SELECT participant, phase, method, angle, statistic,
       avg(value_deg) AS value_deg, count(value_deg) AS n_cycles
FROM cycles GROUP BY participant, phase, method, angle, statistic
ORDER BY participant, phase = 'recovery', method = 'tt',
         list_position(['plane_of_elevation', 'elevation', 'internal_rotation'], angle),
         list_position(['min', 'mean', 'max', 'range'], statistic)
"""

COHORT_SQL = """
SELECT phase, angle, method, statistic, avg(value_deg) AS mean_deg,
       stddev_samp(value_deg) AS sd_deg, count(value_deg) AS n_participants
FROM participant_stats GROUP BY phase, angle, method, statistic
ORDER BY phase = 'recovery',
         list_position(['plane_of_elevation', 'elevation', 'internal_rotation'], angle),
         method = 'tt', list_position(['min', 'mean', 'max', 'range'], statistic)
"""



def _max_diff(a: pa.Table, b: pa.Table) -> float:
    worst = 0.0
    for name in a.column_names:
        x, y = a[name].to_numpy(zero_copy_only=False), b[name].to_numpy(zero_copy_only=False)
        if x.dtype.kind == "f" or y.dtype.kind == "f":
            x, y = x.astype(np.float64), y.astype(np.float64)
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                return float("inf")
            ok = ~np.isnan(x)
            worst = max(worst, float(np.abs(x[ok] - y[ok]).max()) if ok.any() else 0.0)
        elif not np.array_equal(x.astype(str), y.astype(str)):
            return float("inf")
    return worst


def _trial(duration_s: float, seed: int) -> tuple[pa.Table, pa.Table]:
    """(labelled angles, cycles) of one simulated trial through the stages."""
    from pipeline.mapping import MarkerMapping
    from pipeline.simulate import simulate_trial
    from pipeline.stages import angles, frames, landmarks, phases, sync

    trial = simulate_trial("P01", 1, "right", seed=seed, duration_s=duration_s).trial
    m = MarkerMapping.from_dict(trial.info.mapping)
    lm = landmarks.run(trial, m)
    an = angles.run(frames.run(lm, m.trunk, trial.info.inter_acromial_distance_m), lm)
    ph = phases.run_from_angles(sync.run(trial, m), "right", an)
    return phases.label_angles(an, ph), ph.cycles_table()


def main(argv: list[str] | None = None) -> int:
    import duckdb

    from pipeline.stages import stats

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args(argv)
    pa.set_cpu_count(1)
    con = duckdb.connect()
    con.execute("SET threads = 1")

    def sql(query: str, **tables: pa.Table) -> pa.Table:
        for name, table in tables.items():
            con.register(name, table)
        return con.sql(query).to_arrow_table()

    rows = []
    per_trial: list[pa.Table] = []
    for label, duration in (("4 s trial", 4.0), ("60 s trial", 60.0)):
        angles, cycles = _trial(duration, seed=3)
        ours = lambda a=angles, c=cycles: stats.phase_stats(a, c)  # noqa: E731
        theirs = lambda a=angles, c=cycles: sql(PHASE_STATS_SQL, angles=a, cycles=c)  # noqa: E731
        rows.append((f"phase_stats, {label} ({angles.num_rows // 2} frames)", ours, theirs))
        if duration == 4.0:
            per_trial = [stats.phase_stats(*_trial(4.0, seed=s)) for s in range(4)]
    one = pa.concat_tables([t.append_column("participant", pa.array(["P01"] * t.num_rows))
                            for t in per_trial])
    rows.append(("participant_stats, 4 trials of 4 s", lambda: stats.participant_stats(one),
                 lambda: sql(PARTICIPANT_SQL, phase_stats=one)))
    p1 = stats.participant_stats(one)
    rng = np.random.default_rng(0)
    cohort = pa.concat_tables([
        p1.set_column(0, "participant", pa.array([f"P{i:02d}"] * p1.num_rows)).set_column(
            5, "value_deg", pa.array(p1["value_deg"].to_numpy() + rng.normal(0, 5, p1.num_rows)))
        for i in range(25)])
    rows.append(("cohort_stats, 25 participants", lambda: stats.cohort_stats(cohort),
                 lambda: sql(COHORT_SQL, participant_stats=cohort)))
    print(f"{'query':46s} {'pyarrow ms':>10s} {'DuckDB ms':>10s} {'DuckDB/pyarrow':>15s}  max |diff|")
    for name, ours, theirs in rows:
        t_ours, t_theirs = median_s(ours, args.repeat), median_s(theirs, args.repeat)
        a, b = ours(), theirs()
        diff = _max_diff(a.select(b.column_names), b) if a.num_rows == b.num_rows else float("inf")
        print(f"{name:46s} {t_ours * 1e3:10.2f} {t_theirs * 1e3:10.2f} {t_theirs / t_ours:15.1f}  {diff:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
