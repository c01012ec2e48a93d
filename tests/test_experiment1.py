"""Experiment 1 (paper's Fig. 3) through the ``ttpipe gimbal-lock-demo`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.cli import main
from pipeline.experiment1 import paper_reference_angles

pytestmark = pytest.mark.filterwarnings("error")


def test_demo_command_writes_figures_and_table(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["gimbal-lock-demo", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "TT internal rotation" in printed and "a_exact" in printed
    for name in ("fig3a_exact.png", "fig3b_noise.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries
    table = pq.read_table(out / "experiment1.parquet")
    assert table.num_rows == 400
    df = table.to_pandas()
    for panel, noise in (("a_exact", False), ("b_noise", True)):
        rows = df[df["panel"] == panel].sort_values("sample")
        # the reference is the paper's, rebuilt here from its seed, not from the table code
        ref = np.zeros((200, 3))
        ref[:, 2] = np.arange(-100, 100)
        if noise:
            state = np.random.get_state()  # noqa: NPY002 (the paper's legacy global seeding)
            np.random.seed(0)  # noqa: NPY002 (the paper's legacy global seeding)
            ref += 2 * (np.random.rand(200, 3) - 0.5)  # noqa: NPY002 (the paper's legacy global seeding)
            np.random.set_state(state)  # noqa: NPY002 (the paper's legacy global seeding)
        np.testing.assert_array_equal(rows["ref_rotation_deg"].to_numpy(), ref[:, 2])
        np.testing.assert_array_equal(rows["ref_theta2_deg"].to_numpy(), ref[:, 1])
        rot_err = (rows["tt_rotation_deg"].to_numpy() - ref[:, 2] + 180) % 360 - 180
        assert np.max(np.abs(rot_err)) < 1e-9
        elev_err = rows["tt_elevation_deg"].to_numpy() - np.abs(ref[:, 1])
        assert np.max(np.abs(elev_err)) < 1e-9
        if not noise:
            # SciPy: third angle forced to 0 in gimbal lock -> wrong by the whole rotation
            th3 = rows["scipy_yxy_theta3_deg"].to_numpy()
            assert np.max(np.abs((th3 - ref[:, 2] + 180) % 360 - 180)) > 10
            assert rows["tt_plane_deg"].isna().all()  # undefined at exactly 0° elevation
            assert rows["yxy_theta3_deg"].isna().all()
    meta = json.loads(table.schema.metadata[b"ttpipe"])
    assert meta["errors"]["a_exact"]["scipy_gimbal_lock_warning"] is True
    assert meta["errors"]["b_noise"]["scipy_gimbal_lock_warning"] is False


def test_reference_noise_is_the_papers_global_seed_stream() -> None:
    state = np.random.get_state()  # noqa: NPY002 (the paper's legacy global seeding)
    try:
        np.random.seed(0)  # noqa: NPY002 (the paper's legacy global seeding)
        expected = 2 * (np.random.rand(200, 3) - 0.5)  # noqa: NPY002 (the paper's legacy global seeding)
    finally:
        np.random.set_state(state)  # noqa: NPY002 (the paper's legacy global seeding)
    ref = paper_reference_angles(True)
    np.testing.assert_array_equal(ref[:, :2], expected[:, :2])
    np.testing.assert_array_equal(ref[:, 2], np.arange(-100, 100) + expected[:, 2])


def test_out_must_be_a_directory(tmp_path: Path, capsys) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["gimbal-lock-demo", "--out", str(f)]) == 2
    assert "not a directory" in capsys.readouterr().err
