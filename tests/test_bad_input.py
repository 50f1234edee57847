"""The bad-input catalogue (issue 17): every public entry point fed its bad inputs gives a clear error
that names the problem, and nothing is sent or written. docs/ARCHITECTURE.md lists the catalogue."""

from __future__ import annotations

import os
import re

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch

from robozoo.envs import make_env

#: one env per family (the cheap ones; robosuite takes ~2 s to build)
ENVS = [("zoo:reach-2dof", {}), ("zoo:reach-3dof", {"num_envs": 4}), ("dmc:reacher-easy", {}),
        ("zoo:kinova-reach", {}), ("robosuite:Lift", {}), ("twin:braccio", {"camera": "none"})]


@pytest.mark.parametrize("spec, options", ENVS, ids=[s for s, _ in ENVS])
def test_every_env_refuses_nan_and_misshaped_actions_before_stepping(spec, options):
    env = make_env(spec, **options)
    try:
        td = env.reset()
        shape = env.action_spec.shape
        bad = torch.zeros(shape)
        bad.view(-1)[0] = float("nan")
        td["action"] = bad
        with pytest.raises(ValueError, match=r"non-finite entries.*nothing was sent"):
            env.step(td)
        td["action"] = torch.zeros(shape).view(-1)[0].expand(*shape).clone() * float("inf")
        with pytest.raises(ValueError, match="non-finite"):
            env.step(td)
        wrong = [torch.zeros(*shape[:-1], shape[-1] + 1)]  # one entry too many
        if not env.batch_size:
            wrong.append(torch.zeros(1, *shape))  # a [1, A] action on an unbatched env
        for action in wrong:
            td["action"] = action
            with pytest.raises(ValueError, match=re.escape(f"the action has shape {tuple(action.shape)}, expected "
                                                           f"{tuple(shape)}")):
                env.step(td)
        td["action"] = torch.zeros(shape)
        env.step(td)  # a good action still steps
    finally:
        env.close()
