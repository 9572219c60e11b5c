"""Flight figures (paper Fig. 3 snapshots, Fig. 4 tracking, solve times) on a synthetic trajectory."""

from __future__ import annotations

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from vk.geometry.boxes import ObstacleSet
from vk.service.flight_plots import (
    FLIGHT_COLUMNS,
    plot_snapshots,
    plot_solve_times,
    plot_tracking,
    write_flight_figures,
)

R = 0.557
TARGET = [2.0, 0.0, 5.0, 0.0, 0.0, 0.0]
DT = 0.02
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def obstacles() -> ObstacleSet:
    return ObstacleSet.from_specs(
        [
            {"center": [2, 0, 0.5], "size": [0.5, 2, 2]},
            {"center": [-1.5, 0, 1], "size": [0.5, 3, 3]},
            {"center": [0, 0, 3], "size": [2, 2, 0.5]},
        ]
    )


@pytest.fixture(scope="module")
def trajectory(obstacles) -> pd.DataFrame:
    """120 steps at 20 ms along a smooth Bezier curve from (0, 0, 0) to (2, 0, 5)."""
    n = 120
    t = np.arange(n) * DT
    s = np.clip(t / (n * DT * 0.9), 0, 1)
    s = s * s * (3 - 2 * s)  # smoothstep: starts and ends at rest
    p0, c, p1 = np.zeros(3), np.array([2.2, 0.3, 1.8]), np.array(TARGET[:3])
    P = (1 - s)[:, None] ** 2 * p0 + (2 * s * (1 - s))[:, None] * c + (s**2)[:, None] * p1
    V = np.gradient(P, DT, axis=0)
    df = pd.DataFrame({"t": t, "step": np.arange(n)})
    for i, axis in enumerate("xyz"):
        df[f"p_{axis}"], df[f"v_{axis}"] = P[:, i], V[:, i]
        df[f"box_lo_{axis}"], df[f"box_hi_{axis}"] = P[:, i] - 0.9, P[:, i] + 0.9
    for name in ("eta_phi", "eta_theta", "eta_psi", "omega_x", "omega_y", "omega_z"):
        df[name] = 0.0
    for j in range(6):
        df[f"u_{j}"] = 2900.0
    df.loc[55:57, [c for c in df.columns if c.startswith("box_")]] = np.nan  # steps without a box
    df["mode"] = "nominal"
    df.loc[40:47, "mode"] = "backup"
    df["status"] = np.where(df["mode"] == "nominal", "feasible", "infeasible")
    df["counter"] = (df["mode"] != "nominal").cumsum()
    rng = np.random.default_rng(0)
    df["solve_ms"] = rng.lognormal(np.log(6.0), 0.3, n)
    df.loc[10, "solve_ms"] = np.nan
    df["iterations"] = 12
    df["clearance"] = [obstacles.min_clearance(p, R) for p in P]
    return df


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def test_write_flight_figures_writes_three_pngs(trajectory, obstacles, tmp_path):
    out = tmp_path / "figs"
    open_before = plt.get_fignums()
    paths = write_flight_figures(trajectory, obstacles, R, TARGET, out)
    assert [p.name for p in paths] == ["snapshots.png", "tracking.png", "solve_times.png"]
    for p in paths:
        assert p.parent == out and p.stat().st_size > 10_000
        assert p.read_bytes()[:8] == PNG_MAGIC
        h, w, _ = mpimg.imread(p).shape
        assert 300 < h < 3000 and 500 < w < 3000
    h, w, _ = mpimg.imread(paths[0]).shape
    assert w > h  # 2 x 3 panels
    assert plt.get_fignums() == open_before  # its own figures are closed


def test_snapshots_panels_share_limits(trajectory, obstacles):
    times = (0.0, 0.4, 0.6, 1.0, 1.4, 2.0)
    fig = plot_snapshots(trajectory, obstacles, R, TARGET, times=times)
    axes = fig.axes
    assert len(axes) == 6 and all(ax.name == "3d" for ax in axes)
    assert [ax.get_title() for ax in axes] == [f"t = {x:.2f} s" for x in times]
    limits = [(ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()) for ax in axes]
    assert all(np.allclose(lim, limits[0]) for lim in limits)
    (x0, x1), (y0, y1), (z0, z1) = limits[0]
    assert x0 <= -1.75 and x1 >= 2.25 and z0 <= -0.5 and z1 >= 5.0 + R  # obstacles, target, sphere
    assert np.isclose(x1 - x0, z1 - z0) and np.isclose(y1 - y0, z1 - z0)  # equal aspect
    # the flown line in panel 2 (t = 0.4 s) ends where the vehicle is at step 20
    flown = next(ln for ln in axes[1].get_lines() if ln.get_label() == "flown")
    xs, ys, zs = flown.get_data_3d()
    assert len(xs) == 21
    assert np.allclose([xs[-1], ys[-1], zs[-1]], trajectory.loc[20, ["p_x", "p_y", "p_z"]].to_numpy(float))


def test_snapshot_time_after_end_is_flagged(trajectory, obstacles):
    t_end = trajectory["t"].iloc[-1]
    fig = plot_snapshots(trajectory, obstacles, R, TARGET, times=(0.4, 1.12, 5.0))
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[0] == "t = 0.40 s"
    assert titles[1].startswith("t = 1.12 s") and "no box" in titles[1]  # step 56 has no box
    assert titles[2].startswith("t = 5.00 s") and "after the end" in titles[2] and f"{t_end:.2f}" in titles[2]
    flown = next(ln for ln in fig.axes[2].get_lines() if ln.get_label() == "flown")
    assert len(flown.get_data_3d()[0]) == len(trajectory)


def test_tracking_lines_hold_the_data(trajectory):
    fig = plot_tracking(trajectory, TARGET)
    axes = fig.axes
    assert len(axes) == 6
    t = trajectory["t"].to_numpy()
    for i, axis in enumerate("xyz"):
        for j, (col, ref) in enumerate(((f"p_{axis}", TARGET[i]), (f"v_{axis}", 0.0))):
            lines = {ln.get_label(): ln for ln in axes[2 * i + j].get_lines()}
            assert np.allclose(lines[col].get_xdata(), t)
            assert np.allclose(lines[col].get_ydata(), trajectory[col].to_numpy())
            assert np.allclose(lines["reference"].get_ydata(), ref)
            assert lines["reference"].get_color() == "tab:red"
    assert axes[4].get_xlabel() == "t [s]" and axes[5].get_xlabel() == "t [s]"
    # one shaded span per axis, covering steps 40..47
    labels = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert any(label.startswith("mode != nominal (backup)") for label in labels)
    assert all(len(ax.patches) == 1 for ax in axes)
    span = axes[0].patches[0]
    assert np.isclose(span.get_x(), 40 * DT) and np.isclose(span.get_x() + span.get_width(), 48 * DT)


def test_all_nominal_has_no_shading(trajectory):
    df = trajectory.assign(mode="nominal")
    assert all(len(ax.patches) == 0 for ax in plot_tracking(df, TARGET).axes)


def test_solve_times_marks_median_p99_max(trajectory):
    fig = plot_solve_times(trajectory, period_ms=20.0)
    ax = fig.axes[0]
    ms = trajectory["solve_ms"].dropna().to_numpy()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert f"median {np.median(ms):.2f} ms" in labels
    assert f"p99 {np.percentile(ms, 99):.2f} ms" in labels
    assert f"max {ms.max():.2f} ms" in labels
    assert "sampling period 20 ms" in labels
    assert sum(p.get_height() for p in ax.patches) == len(ms)  # the NaN is left out
    no_period = plot_solve_times(trajectory, period_ms=None).axes[0]
    assert not any("sampling" in t.get_text() for t in no_period.get_legend().get_texts())


@pytest.mark.parametrize(
    ("call", "col"),
    [
        (lambda df, ob: plot_snapshots(df, ob, R, TARGET), "box_hi_z"),
        (lambda df, ob: plot_tracking(df, TARGET), "v_y"),
        (lambda df, ob: plot_solve_times(df), "solve_ms"),
    ],
    ids=["snapshots", "tracking", "solve_times"],
)
def test_missing_column_is_named(trajectory, obstacles, call, col):
    with pytest.raises(ValueError, match=rf"missing columns: {col}$"):
        call(trajectory.drop(columns=[col]), obstacles)


def test_all_missing_columns_are_named(trajectory):
    with pytest.raises(ValueError, match=r"missing columns: t, p_x, mode$"):
        plot_tracking(trajectory.drop(columns=["mode", "p_x", "t"]), TARGET)


@pytest.mark.parametrize("col", ["p_z", "mode", "box_lo_x", "solve_ms"])
def test_write_flight_figures_missing_column(trajectory, obstacles, tmp_path, col):
    assert col in FLIGHT_COLUMNS
    with pytest.raises(ValueError, match=rf"missing columns: .*{col}"):
        write_flight_figures(trajectory.drop(columns=[col]), obstacles, R, TARGET, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing written


def test_empty_trajectory_raises(trajectory, obstacles, tmp_path):
    empty = trajectory.iloc[:0]
    for call in (
        lambda: plot_snapshots(empty, obstacles, R, TARGET),
        lambda: plot_tracking(empty, TARGET),
        lambda: plot_solve_times(empty),
        lambda: write_flight_figures(empty, obstacles, R, TARGET, tmp_path),
    ):
        with pytest.raises(ValueError, match="trajectory is empty"):
            call()
