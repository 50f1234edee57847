"""DDPG learning sweep: DDPG vs DDPG + demos (50/50 batches) vs DDPG + demos + Q-filtered BC, over seeds.

    python benchmarks/ddpg_learning.py --task kinova|reacher [--seeds 0 1 2] [--jobs 2] [-- --total-env-steps N]

Every run is ``recipes/ddpg.py`` as a user runs it, driven by ``learning_sweep.py`` (one
subprocess per run, resumable; arguments after ``--`` go to every run).

Variants (the ADQN paper's future work, with Nair et al. 2018's demo terms):

====================  ==========================================================
``ddpg``              no demos
``ddpg_demos``        ``--demos 50``: symmetric 50/50 demo/agent batches
``ddpg_bc``           ``--demos 50 --lambda-bc 1``: the same, plus Q-filtered BC
``ddpg_bc_nofilter``  the same BC term on every demo row (``--no-q-filter``)
``ddpg_bc_nstep``     ``ddpg_bc`` with D4PG's 10-step targets (``--n-step 10``)
``ddpg_nair``         Nair et al.'s pieces: BC (λ = 10), HER (``--her 0.8``), the clipped
                      target (``--target-range auto``), γ = 0.95; kinova only
``ddpg_her``          the same without demos: HER, the clipped target, γ = 0.95; kinova only
``ddpg_nair_q2``      ``ddpg_nair`` with two critics and TD3's clipped double-Q target
                      (``--num-qs 2``): the item-2 recipe of docs/RESULTS.md; kinova only
``ddpg_her_q2``       ``ddpg_her`` with ``--num-qs 2`` (its no-demo control); kinova only
====================  ==========================================================

Tasks: ``kinova`` (continuous ``zoo:kinova-reach``, judged by success rate) and ``reacher``
(``dmc:reacher-easy``, 100 steps with action repeat 2, judged by return: a random policy
touches the target in 20 % of its episodes, so success says little there).
"""

from __future__ import annotations

from learning_sweep import sweep

VARIANTS = {"ddpg": [], "ddpg_demos": ["--demos", "50"], "ddpg_bc": ["--demos", "50", "--lambda-bc", "1"],
            "ddpg_bc_nofilter": ["--demos", "50", "--lambda-bc", "1", "--no-q-filter"],
            "ddpg_bc_nstep": ["--demos", "50", "--lambda-bc", "1", "--n-step", "10"],
            "ddpg_nair": ["--demos", "50", "--lambda-bc", "10", "--her", "0.8", "--target-range", "auto",
                          "--gamma", "0.95"],
            "ddpg_her": ["--her", "0.8", "--target-range", "auto", "--gamma", "0.95"]}
VARIANTS |= {f"{name}_q2": VARIANTS[name] + ["--num-qs", "2"] for name in ("ddpg_nair", "ddpg_her")}
TASKS = {"kinova": [], "reacher": ["--env", "dmc:reacher-easy", "--env-options", "max_steps=100,frame_skip=2"]}
METRICS = {"kinova": "success_rate", "reacher": "return_mean"}

if __name__ == "__main__":
    sweep("ddpg.py", VARIANTS, TASKS, metrics=METRICS, description=__doc__.splitlines()[0],
          default_variants=[v for v in VARIANTS if not v.startswith(("ddpg_nair", "ddpg_her"))])  # those: --variants, kinova
