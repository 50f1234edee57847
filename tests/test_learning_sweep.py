"""benchmarks/learning_sweep.py: the AUC by hand and the summary table from run folders."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from learning_sweep import auc, summarise  # noqa: E402


def test_auc_is_the_trapezoid_mean_over_the_step_range():
    steps, values = np.array([0.0, 100.0, 300.0]), np.array([0.0, 0.5, 1.0])
    assert auc(steps, values) == pytest.approx((0.25 * 100 + 0.75 * 200) / 300)


@pytest.mark.parametrize("metric", ["success_rate", "return_mean"])
def test_summarise_reads_every_seed_and_writes_table_and_curves(tmp_path, metric):
    for variant, level in (("a", 0.2), ("b", 0.6)):
        for seed in (0, 1):
            run = tmp_path / variant / f"seed{seed}"
            run.mkdir(parents=True)
            hist = [{"env_steps": s, "success_rate": level * s / 200 + 0.1 * seed, "return_mean": 10 * s / 200 + seed,
                     "wall_s": s / 10} for s in (0, 100, 200)]
            (run / "summary.json").write_text(json.dumps({"eval_history": hist}))
    result = summarise(tmp_path, ["a", "b"], [0, 1], metric)
    rows = result["variants"]
    if metric == "success_rate":
        assert rows["b"]["final_per_seed"] == pytest.approx([0.6, 0.7])
        assert rows["a"]["auc_mean"] == pytest.approx(0.1 + 0.05)  # mean of the seeds' (0.1, 0.2) trapezoids
    else:
        assert rows["a"]["final_mean"] == pytest.approx(10.5)
    assert (tmp_path / "curves.png").stat().st_size > 0
    table = (tmp_path / "results.md").read_text().splitlines()
    assert len(table) == 4 and table[2].startswith("| a |")
