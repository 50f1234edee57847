"""``RunOutputs``: the run folder every recipe writes, and how it resumes.

A run folder (``--out DIR``) holds::

    DIR/config.json          the config (written at start, atomically)
    DIR/metrics.csv          wide: step (env steps) + one column per logged scalar
    DIR/learning_curve.png   one subplot per eval/ metric (all scalars if none) vs env steps
    DIR/summary.json         headline metrics + wall_s + env_steps + config (at finish)
    DIR/checkpoint.pt        the latest save_checkpoint (atomic: temp file, fsync, replace)
    DIR/<exp_name>/          torchrl's logger: scalars/<ns>/<name>.csv (CSVLogger) or
                             events.out.tfevents.* (TensorboardLogger)

Resuming: the checkpoint also stores the metric history logged before it, so a resumed
run restores metrics.csv and the CSV logger's files to exactly that history (rows logged
after the checkpoint, which the resumed run logs again, are dropped, never duplicated);
TensorBoard hides them with ``SummaryWriter(purge_step=...)``.

>>> import json, os, tempfile
>>> from robozoo.common import RunConfig
>>> tmp = tempfile.TemporaryDirectory()
>>> run = RunOutputs(os.path.join(tmp.name, "toy"), RunConfig(), total_env_steps=20)
>>> for step in (10, 20):
...     run.advance(10)
...     run.log({"train/return": 1.0, "eval/success_rate": step / 20}, step=step)
>>> _ = run.save_checkpoint({"weights": [1.0, 2.0]}, step=20)
>>> paths = run.finish({"success_rate": 1.0, "return_mean": 1.0})
>>> summary = json.loads(paths["summary"].read_text())
>>> summary["env_steps"], summary["success_rate"], "wall_s" in summary, summary["config"]["seed"]
(20, 1.0, True, 0)
>>> paths["metrics"].read_text().splitlines()
['step,train/return,eval/success_rate', '10,1.0,0.5', '20,1.0,1.0']
>>> again = RunOutputs(run.out_dir, RunConfig(resume=True), total_env_steps=20, resume=True)
>>> again.load_checkpoint(), again.env_steps
({'weights': [1.0, 2.0]}, 20)
>>> again.close(); tmp.cleanup()
"""

from __future__ import annotations

import csv
import io
import json
import operator
import os
import pickle
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Literal

import torch
from torchrl.record.loggers import CSVLogger, TensorboardLogger
from tqdm import tqdm

from robozoo.common.config import config_to_dict, to_jsonable

__all__ = ["RunOutputs", "NAMESPACES", "atomic_write"]

#: allowed metric namespaces (STYLE.md: namespaced keys)
NAMESPACES = ("train", "eval", "loss")
_RUN_FILES = ("config.json", "metrics.csv", "summary.json", "checkpoint.pt")
_CKPT_FORMAT = "robozoo-checkpoint-v1"


def atomic_write(path: str | os.PathLike, write: Callable[[io.BufferedWriter], Any]) -> Path:
    """Write ``path`` so that readers see the old content or the new, never a partial one.

    Args:
        path: the destination file.
        write: fills a binary temp file in the same folder, which is then fsynced and
            ``os.replace``-d onto ``path``. If it raises, ``path`` is untouched.

    Returns:
        ``Path(path)``.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    dir_fd = os.open(path.parent, os.O_RDONLY)  # make the rename itself durable
    os.fsync(dir_fd)
    os.close(dir_fd)
    return path


def _write_json(path: Path, obj: Any) -> Path:
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    return atomic_write(path, lambda f: f.write(text.encode()))


class _TensorboardLogger(TensorboardLogger):
    """torchrl's TensorboardLogger, plus SummaryWriter's ``purge_step`` (0.14.1 has no
    argument for it) so that a resumed run hides events logged after its checkpoint."""

    def __init__(self, exp_name: str, log_dir: str, purge_step: int | None = None) -> None:
        self._purge_step = purge_step
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        log_dir = os.path.join(self.log_dir, self.exp_name)
        return SummaryWriter(log_dir, purge_step=self._purge_step)


class RunOutputs:
    """The outputs of one recipe run: config, metrics, progress, checkpoint, summary.

    Args:
        out_dir: the run folder (created if missing).
        cfg: the run's config dataclass (or a dict); written to ``config.json``.
        total_env_steps: the env-step budget, for the progress bar.
        logger: ``"csv"`` (torchrl ``CSVLogger``) or ``"tensorboard"``.
        resume: continue the run in ``out_dir`` from its ``checkpoint.pt``. Without a
            checkpoint (a fresh folder, or a run that died before its first one) the run
            starts from step 0, dropping any metrics an earlier attempt logged.
            Without ``resume``, a folder that already holds a run is refused.
        exp_name: the subfolder torchrl's logger writes into.

    Raises:
        FileExistsError: ``out_dir`` holds a run and ``resume`` is False.
        RuntimeError: ``resume`` and ``checkpoint.pt`` is unreadable (nothing is changed).
    """

    def __init__(self, out_dir: str | os.PathLike, cfg: Any, *, total_env_steps: int,
                 logger: Literal["csv", "tensorboard"] = "csv", resume: bool = False,
                 exp_name: str = "metrics") -> None:
        if logger not in ("csv", "tensorboard"):
            raise ValueError(f"logger must be 'csv' or 'tensorboard', got {logger!r}")
        self.out_dir = Path(out_dir)
        self.checkpoint_path = self.out_dir / "checkpoint.pt"
        self.config = config_to_dict(cfg)
        found = [n for n in (*_RUN_FILES, exp_name) if (self.out_dir / n).exists()]
        if found and not resume:
            raise FileExistsError(
                f"{self.out_dir} already holds a run ({', '.join(found)}); pass --resume to "
                "continue it from its checkpoint, or another --out for a new run "
                "(nothing was overwritten)")
        ckpt = self._read_checkpoint() if resume and self.checkpoint_path.exists() else None
        self._state = None if ckpt is None else ckpt["state"]
        self.env_steps = 0 if ckpt is None else int(ckpt["step"])
        self._history: dict[int, dict[str, float]] = {} if ckpt is None else ckpt["metrics"]
        self._wall_offset = 0.0 if ckpt is None else float(ckpt["wall_s"])
        if resume and found and ckpt is None:
            warnings.warn(f"--resume: {self.checkpoint_path} does not exist, so the run "
                          "restarts from step 0 and metrics logged before are dropped",
                          stacklevel=2)
        self.changed_options = self._warn_config_changes()
        try:  # fail here, before any work, where the folder cannot be written
            self.out_dir.mkdir(parents=True, exist_ok=True)
            atomic_write(self.out_dir / ".write_probe", lambda f: f.write(b"")).unlink()
        except OSError as err:
            raise OSError(f"cannot write the run folder {self.out_dir} ({err.strerror or err}): pass --out a "
                          "folder this user can write to") from err
        # a resume with changed options rewrites config.json at its first checkpoint (not before the
        # checkpoint has been loaded: a mismatch must leave the folder as it was)
        self._config_pending = bool(self.changed_options) and ckpt is not None
        if not self._config_pending:
            _write_json(self.out_dir / "config.json", self.config)
        if logger == "csv":
            self._rewrite_csv_logs(self.out_dir / exp_name / "scalars")
            self.logger = CSVLogger(exp_name=exp_name, log_dir=str(self.out_dir))
        else:
            purge = None if not resume else self.env_steps + 1 if ckpt else 0
            self.logger = _TensorboardLogger(exp_name, str(self.out_dir), purge_step=purge)
        if self._history:
            self._write_metrics_csv()
        self._start = time.perf_counter()
        quiet = not sys.stderr.isatty() or bool(os.environ.get("CI"))
        self._bar = tqdm(total=total_env_steps, initial=self.env_steps, unit="step",
                         desc=self.out_dir.name, disable=quiet, dynamic_ncols=True)

    def _read_checkpoint(self) -> dict[str, Any]:
        try:  # tensors, numbers, strings and containers only: loading executes no pickled code
            ckpt = torch.load(self.checkpoint_path, map_location="cpu", weights_only=True)
        except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError,
                ImportError, AttributeError) as err:
            raise RuntimeError(
                f"cannot read checkpoint {self.checkpoint_path} ({type(err).__name__}: "
                f"{err}); it is not a complete robozoo checkpoint. Move it away to restart "
                "from step 0, or pass another --out; nothing in the folder was changed"
            ) from err
        if not isinstance(ckpt, dict) or ckpt.get("format") != _CKPT_FORMAT:
            raise RuntimeError(
                f"{self.checkpoint_path} is not a robozoo checkpoint (expected a dict with "
                f"format={_CKPT_FORMAT!r}, got {type(ckpt).__name__}); it was written by "
                "something else. Move it away or pass another --out")
        return ckpt

    def _warn_config_changes(self) -> dict[str, tuple]:
        old_path = self.out_dir / "config.json"
        old = json.loads(old_path.read_text()) if old_path.exists() else self.config
        changed = {k: (old.get(k), self.config.get(k)) for k in sorted(set(old) | set(self.config))
                   if k != "resume" and old.get(k) != self.config.get(k)}
        if changed:
            warnings.warn(f"resuming {self.out_dir} with changed options {sorted(changed)}; "
                          "config.json now records the new values", stacklevel=3)
        return changed

    def state_mismatch(self, what: str, err: Exception) -> ValueError:
        """The error for a checkpoint whose ``what`` does not load into this run (e.g. another network size):
        it names the options changed since the checkpoint was written and the fix. Nothing was changed."""
        changed = ", ".join(f"--{k.replace('_', '-')} {old!r} -> {new!r}" for k, (old, new) in self.changed_options.items()
                            if k not in ("out", "total_env_steps", "steps")) or "none (was it written by another recipe?)"
        first = str(err).strip().splitlines()[-1].strip() if str(err).strip() else type(err).__name__
        return ValueError(f"resume: {self.checkpoint_path} does not fit this run's {what} ({first}). Options changed "
                          f"since it was written: {changed}. Resume with the options in {self.out_dir / 'config.json'}, "
                          "or pass another --out for a new run; nothing in the folder was changed")

    def _rewrite_csv_logs(self, scalars_dir: Path) -> None:
        """torchrl's CSVExperiment appends to ``scalars/<key>.csv``: rewrite those files
        from the restored history so that the resumed run does not duplicate rows."""
        for csv_file in scalars_dir.rglob("*.csv") if scalars_dir.exists() else ():
            csv_file.unlink()
        for key in self._keys():
            rows = "".join(f"{s},{r[key]}\n" for s, r in sorted(self._history.items()) if key in r)
            path = scalars_dir / f"{key}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, lambda f, rows=rows: f.write(rows.encode()))

    def _keys(self) -> list[str]:
        return list(dict.fromkeys(k for _, row in sorted(self._history.items()) for k in row))

    @property
    def wall_s(self) -> float:
        """Seconds of running time, summed over resumed sessions (up to each checkpoint)."""
        return self._wall_offset + time.perf_counter() - self._start

    def log(self, metrics: dict[str, float], step: int) -> None:
        """Log scalars at ``step`` env steps, through torchrl's logger and into metrics.csv.

        Args:
            metrics: ``{"<ns>/<name>": value}`` with ``<ns>`` one of :data:`NAMESPACES`;
                values are numbers or one-element tensors/arrays.
            step: the env-step count the values belong to (the x axis of the curves).
        """
        step = operator.index(step)
        row = self._history.setdefault(step, {})
        for key, value in metrics.items():
            ns, _, name = key.partition("/") if isinstance(key, str) else ("", "", "")
            if ns not in NAMESPACES or not name:
                raise ValueError(f"metric key {key!r} is not namespaced: expected '<ns>/<name>' "
                                 f"with <ns> one of {NAMESPACES}, e.g. 'eval/return_mean'")
            try:
                value = float(value)
            except (TypeError, ValueError, RuntimeError) as err:
                raise TypeError(f"metric {key!r} must be a number or a one-element tensor, "
                                f"got {value!r}") from err
            row[key] = value
            self.logger.log_scalar(key, value, step=step)
        evals = {k.split("/", 1)[1]: f"{v:.3g}" for k, v in row.items() if k.startswith("eval/")}
        if evals:
            self._bar.set_postfix(evals, refresh=False)

    def advance(self, n_env_steps: int) -> None:
        """Count ``n_env_steps`` more env steps (progress bar and ``env_steps``)."""
        self.env_steps += operator.index(n_env_steps)
        self._bar.update(n_env_steps)

    def save_checkpoint(self, state: dict[str, Any], step: int) -> Path:
        """Atomically write ``checkpoint.pt``: ``state`` plus the metric history so far.

        Args:
            state: anything ``torch.save`` takes (state_dicts, RNG states, counters).
            step: the env-step count ``state`` belongs to; a resumed run starts there.

        Returns:
            the checkpoint's path. A failure mid-write leaves the previous one intact.
        """
        ckpt = {"format": _CKPT_FORMAT, "step": operator.index(step), "state": state,
                "metrics": self._history, "wall_s": self.wall_s}
        atomic_write(self.checkpoint_path, lambda f: torch.save(ckpt, f))
        if self._config_pending:
            _write_json(self.out_dir / "config.json", self.config)
            self._config_pending = False
        self._write_metrics_csv()
        self.logger.flush()
        return self.checkpoint_path

    def load_checkpoint(self) -> dict[str, Any] | None:
        """The ``state`` of the checkpoint this run resumed from, or ``None`` for a run
        that starts from step 0 (no ``resume``, or no checkpoint yet). ``env_steps`` is
        already set to the checkpoint's step."""
        return self._state

    def _write_metrics_csv(self) -> Path:
        keys, buf = self._keys(), io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["step", *keys])
        for step, row in sorted(self._history.items()):
            writer.writerow([step, *(row.get(k, "") for k in keys)])
        text = buf.getvalue().encode()
        return atomic_write(self.out_dir / "metrics.csv", lambda f: f.write(text))

    def _plot(self) -> Path:
        from matplotlib.figure import Figure  # no pyplot: leaves the global backend alone

        keys = [k for k in self._keys() if k.startswith("eval/")] or self._keys()
        fig = Figure(figsize=(6, 2.5 * max(len(keys), 1)), layout="constrained")
        axes = fig.subplots(max(len(keys), 1), 1, squeeze=False)[:, 0]
        for ax, key in zip(axes, keys):
            pts = [(s, r[key]) for s, r in sorted(self._history.items()) if key in r]
            ax.plot(*zip(*pts), marker="o" if len(pts) < 30 else None)
            ax.set(ylabel=key, xlabel="env steps")
            ax.grid(alpha=0.3)
        if not keys:
            axes[0].text(0.5, 0.5, "no metrics logged", ha="center", va="center")
        fig.suptitle(self.out_dir.name)
        path = self.out_dir / "learning_curve.png"
        return atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100))

    def finish(self, summary: dict[str, Any]) -> dict[str, Path]:
        """Write summary.json, metrics.csv and learning_curve.png; close logger and bar.

        Args:
            summary: the headline metrics (``success_rate``, ``return_mean``, ...).
                ``env_steps`` and ``wall_s`` are filled in when absent; ``config`` is
                always the run's config.

        Returns:
            ``{"summary", "metrics", "learning_curve", "config", "logs"}`` -> path, plus
            ``"checkpoint"`` when one was saved.
        """
        out = {**to_jsonable(dict(summary)), "config": self.config}
        if self._config_pending:
            _write_json(self.out_dir / "config.json", self.config)
            self._config_pending = False
        out.setdefault("env_steps", self.env_steps)
        out.setdefault("wall_s", round(self.wall_s, 3))
        paths = {"summary": _write_json(self.out_dir / "summary.json", out),
                 "metrics": self._write_metrics_csv(), "learning_curve": self._plot(),
                 "config": self.out_dir / "config.json",
                 "logs": self.out_dir / self.logger.exp_name}
        if self.checkpoint_path.exists():
            paths["checkpoint"] = self.checkpoint_path
        self.close()
        return paths

    def close(self) -> None:
        """Flush and close torchrl's logger and the progress bar (``finish`` calls it)."""
        self._bar.close()
        self.logger.close()
        for fd in getattr(self.logger.experiment, "files", {}).values():
            fd.close()  # CSVExperiment only closes its files when garbage-collected

    def __enter__(self) -> RunOutputs:
        return self

    def __exit__(self, *exc: object) -> None:  # closes; writes no summary
        self.close()
