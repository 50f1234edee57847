"""Re-evaluate a `recipes/rlpd.py` run's final checkpoint on N fresh episodes (eval seed 1000 + the run's seed).

The runs' own 20-episode evaluations are ±9 points; this gives the final policy's success rate
to ±2.5 at N = 200 (docs/RESULTS.md, "Speed").

    python benchmarks/eval_checkpoint.py RUN_DIR [N]
"""

import json
import sys
from pathlib import Path

import torch

from robozoo.collectors import evaluate
from robozoo.common import seed_everything
from robozoo.recipes.rlpd import Config, make_agent, make_task


def main(run: Path, n: int) -> dict:
    saved = json.loads((run / "config.json").read_text())
    cfg = Config(**{k: v for k, v in saved.items() if k in Config.__dataclass_fields__})
    seed_everything(1000 + cfg.seed)
    env = make_task(cfg, num_envs=cfg.eval_envs)
    env.set_seed(1000 + cfg.seed)
    obs_dim = env.observation_spec["observation"].shape[-1]
    # placeholder stats of the right shape: the checkpoint's own normaliser buffers replace them
    stats = (torch.zeros(obs_dim), torch.ones(obs_dim)) if cfg.obs_norm else None
    actor, loss, _ = make_agent(cfg, env, stats)
    state = torch.load(run / "checkpoint.pt", weights_only=True)["state"]
    loss.load_state_dict(state["loss_module"])
    return {"run": str(run), "env_steps": state["env_steps"], "episodes": n,
            "success_rate": evaluate(env, actor, n)["success_rate"]}


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 200)))
