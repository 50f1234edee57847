"""Recipe --smoke runs, as a user runs them."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_demo_recipe_smoke(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "demo.py"), "--smoke", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "scripted expert success rate" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success_rate"] == 1.0 and summary["demo_success_rate_from_file"] == 1.0
    for name in ("config.json", "metrics.csv", "learning_curve.png", "checkpoint.pt", "demos.hdf5"):
        assert (out / name).exists(), name
    # an existing run is never overwritten without --resume
    again = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "demo.py"), "--smoke", "--out", str(out)], capture_output=True, text=True
    )
    assert again.returncode != 0 and "--resume" in again.stderr


def test_demo_recipe_importable():
    from robozoo.recipes import demo

    assert demo.Config().env == "zoo:reach-2dof" and callable(demo.main)
