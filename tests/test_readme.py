"""The README's API example runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_examples_run(tmp_path, monkeypatch, capsys):
    """Every python block, in order, in one namespace (later blocks build on earlier ones)."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["sampler"]()["is_demo"].sum() == 128
    assert set(namespace["metrics"]) >= {"loss/critic", "loss/actor", "loss/alpha"}
    assert "'success_rate': 1.0" in capsys.readouterr().out
    assert (tmp_path / "demos.hdf5").exists()
