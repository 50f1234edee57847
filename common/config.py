"""Typed recipe configs: a frozen dataclass is the single source of every option.

Each recipe declares one frozen dataclass with a docstring under each field and
subclasses :class:`RunConfig` for the options every run shares (``--out``, ``--seed``,
``--smoke``, ``--resume``, ``--logger``). :func:`parse_config` generates the CLI from
it with `tyro <https://brentyi.github.io/tyro/>`_: field ``offline_ratio`` becomes
``--offline-ratio``, a ``bool`` field ``layernorm`` becomes ``--layernorm/--no-layernorm``,
and a mistyped flag exits with tyro's "Perhaps you meant" message. Presets are small
diffs on a base, as RLPD's config is a diff on SAC's.

>>> import dataclasses
>>> @dataclasses.dataclass(frozen=True)
... class ToyConfig(RunConfig):
...     '''A toy recipe.'''
...     offline_ratio: float = 0.5
...     '''fraction of each batch drawn from the offline buffer'''
...     layernorm: bool = True
...     '''LayerNorm in the critic'''
...     out: str = "runs/toy"
>>> cfg = parse_config(ToyConfig, ["--offline-ratio", "0.25", "--no-layernorm", "--smoke"])
>>> cfg.offline_ratio, cfg.layernorm, cfg.smoke, cfg.out
(0.25, False, True, 'runs/toy')
>>> config_to_dict(cfg)["offline_ratio"]
0.25
>>> gen = seed_everything(0)
>>> torch.rand(1, generator=gen).item() == torch.rand(1, generator=seed_everything(0)).item()
True
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import json
import random
from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypeVar

import numpy as np
import torch
import tyro

__all__ = ["RunConfig", "parse_config", "config_to_dict", "to_jsonable", "seed_everything"]

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Options every recipe run shares. Recipes subclass it (also ``frozen=True``)."""

    out: str = "runs/default"
    """run folder (config.json, metrics.csv, summary.json, learning_curve.png,
    checkpoint.pt); recipes override the default with ``runs/<recipe>``"""
    seed: int = 0
    """seed for python, numpy and torch (see seed_everything)"""
    smoke: bool = False
    """run a tiny budget that finishes in well under a minute"""
    resume: bool = False
    """continue the run in --out from its checkpoint.pt (without it, an existing run is
    never overwritten)"""
    logger: Literal["csv", "tensorboard"] = "csv"
    """scalar logger: torchrl's CSVLogger or TensorboardLogger (metrics.csv is always
    written)"""


def parse_config(cls: type[T], argv: Sequence[str] | None = None) -> T:
    """Parse command-line flags into the frozen config dataclass ``cls``.

    Args:
        cls: a frozen dataclass type whose fields have defaults and docstrings (the
            docstrings become the ``--help`` text).
        argv: the flags, without the program name; ``None`` reads ``sys.argv[1:]``.

    Returns:
        an instance of ``cls``.

    Raises:
        TypeError: ``cls`` is not a frozen dataclass.
        SystemExit: an unknown or malformed flag (tyro prints which, with suggestions),
            or ``--help``.
    """
    params = getattr(cls, "__dataclass_params__", None)
    if not isinstance(cls, type) or params is None or not params.frozen:
        raise TypeError(
            f"parse_config expects a frozen dataclass type, got {cls!r}; declare it with "
            "@dataclasses.dataclass(frozen=True) (subclass robozoo.common.RunConfig)"
        )
    return tyro.cli(cls, args=None if argv is None else list(argv), use_underscores=False)


def resolve_device(name: str) -> torch.device:
    """The training device a recipe's ``--device`` names, or a ValueError naming the fix.

    >>> resolve_device("cpu")
    device(type='cpu')
    """
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"--device {name!r} is not a torch device ({err}); pass --device cpu or --device cuda") from err
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name!r}: torch {torch.__version__} sees no CUDA device on this machine; pass "
                         "--device cpu (the default), or run where a GPU and a CUDA build of torch are installed")
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"--device {name!r}: robozoo trains on cpu or cuda; pass --device cpu or --device cuda")
    return device


def apply_smoke(cfg: T, smoke: dict[str, Any]) -> T:
    """``cfg`` with a recipe's ``--smoke`` budget, when ``cfg.smoke`` is set, except where a flag was given.

    A field still at its default takes the smoke value; a field the user set keeps theirs (a
    flag given with its default value cannot be told apart from one left unset, so it is
    overridden too).
    """
    return override_defaults(cfg, smoke) if cfg.smoke else cfg


def override_defaults(cfg: T, values: dict[str, Any]) -> T:
    """``cfg`` with ``values`` in the fields still at their defaults (a preset: flags the user gave win).

    >>> @dataclasses.dataclass(frozen=True)
    ... class C:
    ...     lr: float = 1e-4
    ...     steps: int = 10
    >>> override_defaults(C(steps=5), {"lr": 1e-3, "steps": 99})
    C(lr=0.001, steps=5)
    """
    default = type(cfg)()
    unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cfg)})
    if unknown:
        raise ValueError(f"override_defaults: {type(cfg).__name__} has no fields {unknown}")
    return dataclasses.replace(cfg, **{k: v for k, v in values.items() if getattr(cfg, k) == getattr(default, k)})


def parse_env_options(text: str) -> dict[str, Any]:
    """``"actions=continuous,max_steps=200"`` -> ``{"actions": "continuous", "max_steps": 200}`` (a recipe's ``--env-options``).

    Values are Python literals where they parse as one (numbers, ``True``/``False``/``None``),
    strings otherwise; :func:`robozoo.envs.make_env` then names any option the env does not take.

    >>> parse_env_options("actions=continuous, max_steps=200, sparse=True")
    {'actions': 'continuous', 'max_steps': 200, 'sparse': True}
    >>> parse_env_options("")
    {}
    """
    import ast

    options: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise ValueError(f"env options must be comma-separated key=value pairs like 'actions=continuous,max_steps=200', "
                             f"got {item!r} in {text!r}")
        try:
            options[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            options[key.strip()] = value.strip()
    return options


def to_jsonable(value: Any) -> Any:
    """Convert ``value`` to plain JSON types (dict, list, str, int, float, bool, None).

    Dataclasses and mappings become dicts, sequences lists, paths and other objects
    ``str``, enums their value, one-element tensors/arrays Python scalars (larger ones
    nested lists). JSON has no NaN or infinity, so non-finite floats become ``None``.

    Args:
        value: any config, summary or metric value.

    Returns:
        an object :func:`json.dumps` accepts with ``allow_nan=False``.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, enum.Enum):
        return to_jsonable(value.value)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu()
        return to_jsonable(value.item() if value.numel() == 1 else value.tolist())
    if isinstance(value, (np.ndarray, np.generic)):
        return to_jsonable(value.item() if value.size == 1 else value.tolist())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return str(value)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-safe dict of a config dataclass (nested dataclasses become nested dicts).

    Args:
        cfg: a dataclass instance (or a mapping, returned JSON-safe).

    Returns:
        ``{field_name: value}`` in field order, see :func:`to_jsonable`.
    """
    if not (dataclasses.is_dataclass(cfg) and not isinstance(cfg, type)) and not isinstance(
        cfg, Mapping
    ):
        raise TypeError(f"config_to_dict expects a dataclass instance or a dict, got {cfg!r}")
    return to_jsonable(cfg)


def seed_everything(seed: int) -> torch.Generator:
    """Seed python's ``random``, numpy's global RNG and torch (CPU and CUDA).

    Args:
        seed: an integer in ``[0, 2**32)`` (numpy's range).

    Returns:
        a fresh ``torch.Generator`` seeded with ``seed``, for code that takes an explicit
        generator instead of the global RNG.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not (
        0 <= int(seed) < 2**32
    ):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}; pass e.g. --seed 0")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # also seeds every CUDA device
    return torch.Generator().manual_seed(seed)


def global_rng_state() -> dict[str, Any]:
    """The state of python's ``random``, numpy's global RNG and torch's CPU generator, in types
    ``torch.load(weights_only=True)`` reads (JSON strings and a uint8 tensor): what a
    checkpoint stores so that a resumed run draws what the uninterrupted one would.

    >>> _ = seed_everything(3); state = global_rng_state(); a = (random.random(), np.random.rand(), torch.rand(1).item())
    >>> set_global_rng_state(state); a == (random.random(), np.random.rand(), torch.rand(1).item())
    True
    """
    kind, key, pos, has_gauss, gauss = np.random.get_state()
    return {"python": json.dumps(random.getstate()),
            "numpy": json.dumps([kind, key.tolist(), int(pos), int(has_gauss), float(gauss)]),
            "torch": torch.get_rng_state()}


def set_global_rng_state(state: dict[str, Any]) -> None:
    """Restore :func:`global_rng_state`'s output."""
    version, internal, gauss = json.loads(state["python"])
    random.setstate((version, tuple(internal), gauss))
    kind, key, pos, has_gauss, cached = json.loads(state["numpy"])
    np.random.set_state((kind, np.asarray(key, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
