"""``vk bench vboc``'s report: its keys, and where the solve time goes (iterations, per-solve time)."""

import pytest
import yaml


def test_bench_vboc_reports_labels_per_solve_second_with_its_iterations(tmp_path, ray_session):
    from vk.service.bench import bench_vboc

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        yaml.safe_dump({"name": "tiny", "problems": 4, "ocp": {"horizon": 6, "dt": 0.04, "substeps": 2, "jit": False}})
    )
    out = bench_vboc(str(cfg), problems=4, workers=(1,), root=str(tmp_path))
    assert out["horizon"] == 6 and len(out["rows"]) == 1
    row = out["rows"][0]
    old_keys = {"workers", "problems", "labelled", "success_rate", "wall_s", "build_s", "labelled_per_s"}
    assert old_keys | {"labelled_per_solve_s", "speedup", "labelled_per_s_per_worker"} <= set(row)
    assert row["workers"] == 1 and row["problems"] == 4 and row["labelled"] == 4
    assert row["solve_s"] > 0 and row["labelled_per_solve_s"] == pytest.approx(row["labelled"] / row["solve_s"])
    iterations = row["mean_iterations"]
    assert iterations >= 1 and iterations * 4 == pytest.approx(round(iterations * 4))  # a mean over the 4 rows
    assert 0 < row["median_solve_ms"] <= 1e3 * row["solve_s"]
