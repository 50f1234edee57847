"""robozoo.common: config -> CLI, seeding, and the run folder (RunOutputs)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from robozoo.common import (
    RunConfig,
    RunOutputs,
    config_to_dict,
    parse_config,
    seed_everything,
)


@dataclasses.dataclass(frozen=True)
class ToyConfig(RunConfig):
    """A toy recipe."""

    offline_ratio: float = 0.5
    """fraction of each batch drawn from the offline buffer"""
    layernorm: bool = True
    """LayerNorm in the critic"""
    hidden: tuple[int, ...] = (256, 256)
    """hidden sizes"""
    out: str = "runs/toy"


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _scalar_file(out: Path, key: str) -> list[tuple[int, float]]:
    lines = (out / "metrics" / "scalars" / f"{key}.csv").read_text().splitlines()
    return [(int(s), float(v)) for s, v in (line.split(",") for line in lines)]


# --- config ---------------------------------------------------------------------------


def test_cli_hyphenated_flags_bools_and_common_fields():
    cfg = parse_config(
        ToyConfig,
        ["--offline-ratio", "0.25", "--no-layernorm", "--smoke", "--out", "/tmp/x",
         "--seed", "3", "--resume", "--logger", "tensorboard", "--hidden", "64", "64", "64"],
    )
    assert cfg == ToyConfig(offline_ratio=0.25, layernorm=False, smoke=True, out="/tmp/x",
                            seed=3, resume=True, logger="tensorboard", hidden=(64, 64, 64))
    defaults = parse_config(ToyConfig, [])
    assert defaults == ToyConfig() and defaults.out == "runs/toy" and defaults.layernorm
    assert parse_config(ToyConfig, ["--layernorm"]).layernorm is True


def test_cli_help_uses_field_docstrings(capsys):
    with pytest.raises(SystemExit) as exc:
        parse_config(ToyConfig, ["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "--offline-ratio" in text and "offline buffer" in text
    assert "--no-layernorm" in text and "A toy recipe." in text


def test_cli_typo_fails_with_suggestion(capsys):
    with pytest.raises(SystemExit) as exc:
        parse_config(ToyConfig, ["--ofline-ratio", "0.3"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--ofline-ratio" in err and "--offline-ratio" in err
    with pytest.raises(SystemExit):
        parse_config(ToyConfig, ["--logger", "wandb"])


def test_config_frozen_and_non_frozen_rejected():
    cfg = ToyConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 1  # type: ignore[misc]

    @dataclasses.dataclass
    class Loose:
        x: int = 1

    with pytest.raises(TypeError, match="frozen"):
        parse_config(Loose, [])


def test_config_to_dict_is_json_safe():
    @dataclasses.dataclass(frozen=True)
    class Odd(RunConfig):
        path: Path = Path("/a/b")
        clip: float = math.inf
        t: torch.Tensor = dataclasses.field(default_factory=lambda: torch.tensor([2.5]))

    d = config_to_dict(Odd())
    assert d["path"] == "/a/b" and d["clip"] is None and d["t"] == 2.5
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert list(config_to_dict(ToyConfig()))[:5] == ["out", "seed", "smoke", "resume", "logger"]
    assert config_to_dict(ToyConfig())["hidden"] == [256, 256]


def test_seed_everything_is_deterministic():
    def draw(gen):
        return (random.random(), np.random.rand(), torch.rand(2).tolist(),
                torch.rand(2, generator=gen).tolist())

    first, second = draw(seed_everything(7)), draw(seed_everything(7))
    assert first == second
    assert draw(seed_everything(8)) != first
    for bad in (-1, 2**32, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            seed_everything(bad)


# --- RunOutputs -----------------------------------------------------------------------


def test_run_outputs_writes_the_run_folder(tmp_path):
    cfg = ToyConfig(out=str(tmp_path / "run"), seed=4)
    run = RunOutputs(cfg.out, cfg, total_env_steps=30)
    out = Path(cfg.out)
    assert json.loads((out / "config.json").read_text()) == config_to_dict(cfg)
    run.advance(10)
    run.log({"train/return": 1.5, "loss/critic": torch.tensor(0.25)}, step=10)
    run.advance(10)
    run.log({"eval/success_rate": 0.5, "eval/return_mean": 3.0}, step=20)
    run.log({"train/return": 2.5}, step=20)  # same step: merged into one row
    run.advance(10)
    run.log({"eval/success_rate": 1.0, "eval/return_mean": 4.0, "train/return": 3.5}, step=30)
    paths = run.finish({"success_rate": 1.0, "return_mean": 4.0, "extra": np.float32(2.0)})

    summary = json.loads(paths["summary"].read_text())
    assert summary["success_rate"] == 1.0 and summary["return_mean"] == 4.0
    assert summary["extra"] == 2.0 and summary["env_steps"] == 30
    assert summary["wall_s"] >= 0 and summary["config"] == config_to_dict(cfg)

    rows = _rows(paths["metrics"])
    assert list(rows[0]) == ["step", "train/return", "loss/critic", "eval/success_rate",
                             "eval/return_mean"]
    assert [r["step"] for r in rows] == ["10", "20", "30"]
    assert rows[0]["eval/success_rate"] == "" and rows[0]["loss/critic"] == "0.25"
    assert rows[1]["train/return"] == "2.5" and rows[2]["eval/return_mean"] == "4.0"

    assert paths["learning_curve"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _scalar_file(out, "eval/success_rate") == [(20, 0.5), (30, 1.0)]
    assert not list(out.glob(".*.tmp"))


def test_summary_keeps_recipe_values_and_plots_without_eval(tmp_path):
    run = RunOutputs(tmp_path / "r", {"seed": 0}, total_env_steps=5)
    run.log({"train/return": 1.0}, step=5)
    paths = run.finish({"wall_s": 12.0, "env_steps": 99, "success_rate": math.nan})
    summary = json.loads(paths["summary"].read_text())
    assert summary["wall_s"] == 12.0 and summary["env_steps"] == 99
    assert summary["success_rate"] is None and summary["config"] == {"seed": 0}
    assert paths["learning_curve"].stat().st_size > 0


def test_log_rejects_unnamespaced_keys_and_non_scalars(tmp_path):
    with RunOutputs(tmp_path / "r", RunConfig(), total_env_steps=1) as run:
        with pytest.raises(ValueError, match="namespaced"):
            run.log({"return": 1.0}, step=0)
        with pytest.raises(ValueError, match="namespaced"):
            run.log({"eval/": 1.0}, step=0)
        with pytest.raises(TypeError, match="eval/x"):
            run.log({"eval/x": torch.ones(3)}, step=0)


def test_refuses_to_overwrite_existing_run(tmp_path):
    out = tmp_path / "run"
    RunOutputs(out, ToyConfig(seed=1), total_env_steps=1).finish({"return_mean": 0.0})
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(FileExistsError, match="--resume") as exc:
        RunOutputs(out, ToyConfig(seed=2), total_env_steps=1)
    assert "--out" in str(exc.value) and str(out) in str(exc.value)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    RunOutputs(tmp_path / "empty", ToyConfig(), total_env_steps=1).close()  # fresh folder: fine
    (tmp_path / "existing_empty").mkdir()
    RunOutputs(tmp_path / "existing_empty", ToyConfig(), total_env_steps=1).close()


def test_checkpoint_is_atomic(tmp_path, monkeypatch):
    run = RunOutputs(tmp_path / "r", RunConfig(), total_env_steps=10)
    run.save_checkpoint({"w": torch.arange(3)}, step=5)
    real_save = torch.save

    def broken_save(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        run.save_checkpoint({"w": torch.arange(100)}, step=10)
    monkeypatch.setattr(torch, "save", real_save)
    run.close()
    assert [p.name for p in (tmp_path / "r").iterdir() if p.name.endswith(".tmp")] == []
    again = RunOutputs(tmp_path / "r", RunConfig(), total_env_steps=10, resume=True)
    assert torch.equal(again.load_checkpoint()["w"], torch.arange(3)) and again.env_steps == 5
    again.close()


def test_resume_restores_state_and_keeps_metric_history(tmp_path):
    out = tmp_path / "run"
    run = RunOutputs(out, ToyConfig(), total_env_steps=40)
    for step in (10, 20):
        run.advance(10)
        run.log({"eval/return_mean": float(step), "train/return": step / 10}, step=step)
    run.save_checkpoint({"actor": {"w": torch.ones(2)}, "updates": 7}, step=20)
    run.advance(10)
    run.log({"eval/return_mean": 999.0}, step=30)  # logged after the checkpoint, then a crash
    run.close()

    resumed = RunOutputs(out, ToyConfig(resume=True), total_env_steps=40, resume=True)
    state = resumed.load_checkpoint()
    assert state["updates"] == 7 and torch.equal(state["actor"]["w"], torch.ones(2))
    assert resumed.env_steps == 20
    assert [r["step"] for r in _rows(out / "metrics.csv")] == ["10", "20"]
    assert _scalar_file(out, "eval/return_mean") == [(10, 10.0), (20, 20.0)]
    for step in (30, 40):
        resumed.advance(10)
        resumed.log({"eval/return_mean": float(step)}, step=step)
    paths = resumed.finish({"return_mean": 40.0})

    rows = _rows(paths["metrics"])
    assert [(r["step"], r["eval/return_mean"]) for r in rows] == [
        ("10", "10.0"), ("20", "20.0"), ("30", "30.0"), ("40", "40.0")]
    assert rows[1]["train/return"] == "2.0"
    assert _scalar_file(out, "eval/return_mean") == [(10, 10.0), (20, 20.0), (30, 30.0),
                                                     (40, 40.0)]
    assert json.loads(paths["summary"].read_text())["env_steps"] == 40


def test_resume_warns_on_changed_config(tmp_path):
    RunOutputs(tmp_path / "r", ToyConfig(seed=1), total_env_steps=1).close()
    with pytest.warns(UserWarning) as record:
        RunOutputs(tmp_path / "r", ToyConfig(seed=2), total_env_steps=1, resume=True).close()
    messages = " ".join(str(w.message) for w in record)
    assert "['seed']" in messages and "step 0" in messages  # changed option; no checkpoint
    assert json.loads((tmp_path / "r" / "config.json").read_text())["seed"] == 2


def test_resume_without_checkpoint_starts_from_zero(tmp_path):
    run = RunOutputs(tmp_path / "r", RunConfig(), total_env_steps=10, resume=True)
    assert run.load_checkpoint() is None and run.env_steps == 0
    run.log({"eval/x": 1.0}, step=0)
    run.close()
    with pytest.warns(UserWarning, match="does not exist"):
        again = RunOutputs(tmp_path / "r", RunConfig(), total_env_steps=10, resume=True)
    again.log({"eval/x": 2.0}, step=0)
    assert _scalar_file(tmp_path / "r", "eval/x") == [(0, 2.0)]
    again.close()


def test_corrupt_checkpoint_gives_clear_error_and_changes_nothing(tmp_path):
    run = RunOutputs(tmp_path / "r", ToyConfig(seed=1), total_env_steps=10)
    run.save_checkpoint({"w": 1}, step=1)
    run.close()
    ckpt = tmp_path / "r" / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:40])
    config_before = (tmp_path / "r" / "config.json").read_bytes()
    with pytest.raises(RuntimeError, match="cannot read checkpoint") as exc:
        RunOutputs(tmp_path / "r", ToyConfig(seed=2), total_env_steps=10, resume=True)
    assert str(ckpt) in str(exc.value)
    assert (tmp_path / "r" / "config.json").read_bytes() == config_before
    torch.save({"not": "ours"}, ckpt)
    with pytest.raises(RuntimeError, match="not a robozoo checkpoint"):
        RunOutputs(tmp_path / "r", ToyConfig(), total_env_steps=10, resume=True)


def test_tensorboard_logger_writes_event_files_and_resumes(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "tb"
    run = RunOutputs(out, ToyConfig(logger="tensorboard"), total_env_steps=20, logger="tensorboard")
    run.log({"eval/return_mean": 1.0}, step=10)
    run.save_checkpoint({}, step=10)
    run.log({"eval/return_mean": 999.0}, step=20)  # after the checkpoint
    run.close()
    resumed = RunOutputs(out, ToyConfig(logger="tensorboard"), total_env_steps=20,
                         logger="tensorboard", resume=True)
    resumed.log({"eval/return_mean": 2.0}, step=20)
    resumed.finish({"return_mean": 2.0})

    assert list((out / "metrics").glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(out / "metrics"))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("eval/return_mean")] == [(10, 1.0), (20, 2.0)]
    assert [r["eval/return_mean"] for r in _rows(out / "metrics.csv")] == ["1.0", "2.0"]
