"""``ttpipe gimbal-lock-demo``: Experiment 1 of the paper (Fig. 3), rotation with the arm at the side."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output directory (created): fig3a_exact.png, fig3b_noise.png, experiment1.parquet",
    )


def run(args: argparse.Namespace) -> int:
    from pipeline.experiment1 import run_experiment1, write_outputs

    panels = run_experiment1()
    paths = write_outputs(args.out, panels)
    for p in panels:
        print(
            f"{p.key}: max |error| vs reference (deg): "
            f"TT elevation {p.tt_elevation_error_deg:.3g}, "
            f"TT internal rotation {p.tt_rotation_error_deg:.3g}, "
            f"Euler YXY theta3 (SciPy) {p.yxy_theta3_error_deg:.3g}; "
            f"SciPy gimbal-lock warning: {'yes' if p.scipy_warned else 'no'}"
        )
    for path in paths.values():
        print(f"wrote {path}")
    return 0
