"""Imitation-learning sweep: learners x data (the 10 sources, MimicGen-generated, Demo-Noise) x tasks x seeds.

    python benchmarks/bc_learning.py --task square_generated [--variants chunk diffusion] [--seeds 0 1] [--jobs 2]
        [-- --steps 60000 --eval-every 10000]

Every run is ``recipes/bc.py`` as a user runs it, driven by ``learning_sweep.py`` (one subprocess per
run, one torch thread, resumable; arguments after ``--`` go to every run). A task is a demo file:
``<task>_<data>`` reads ``runs/mg_<task>/{sources,demo,demo_noise}.hdf5`` (``recipes/mimicgen.py
--out runs/mg_<task>`` writes the first two; ``--method demo_noise --out runs/mg_<task>_dn`` the third,
copied there as ``demo_noise.hdf5``), or ``runs/dmg_<task>/`` for DexMimicGen's (``recipes/dexmimicgen.py``;
``twoarmlift``, ``twoarmhandover``, ``twoarmtransport``, ``twoarmliftdex``, ``twoarmliftgr1``); any other run
folder ``mg_<name>`` / ``dmg_<name>`` with its sources is the task ``<name>`` (an ablation's generation:
``--out runs/dmg_twoarmtransport_transform`` is ``twoarmtransport_transform_generated``).
``ROBOZOO_DEMOS_ROOT=DIR`` reads another folder of such runs.

Variants (the learners; each family's defaults are ``recipes/bc.py``'s ``MODEL_DEFAULTS``):

======================  ===========================================================================
``chunk``               ``--model chunk``: MLP, 2 frames -> 16 actions, predict again every step, L1
``chunk_exec8``         the same, running 8 of the 16 actions per prediction (Diffusion Policy's)
``chunk_te``            the same with ACT's temporal ensembling (m = 0.01)
``act``                 ``--model act``: torchrl's ACTModel / ACTLoss
``diffusion``           ``--model diffusion``: DDPM training, 10 DDIM steps, EMA, execute 8 of 16
``diffusion_exec1``     the same, predicting again every step (as ``chunk``)
``bc_rnn_mimicgen``     ``--preset mimicgen``: BC-RNN at MimicGen's low-dim settings
``bc_rnn``              ``--model bc_rnn``: robomimic's defaults (lr 1e-4)
======================  ===========================================================================

Writes ``DIR/curves.png``, ``DIR/results.json`` and ``DIR/results.md`` with the last and the best
evaluation of every run (see ``learning_sweep.py``).
"""

from __future__ import annotations

import os
from pathlib import Path

from learning_sweep import ROOT, sweep

VARIANTS = {"chunk": ["--model", "chunk"], "chunk_exec8": ["--model", "chunk", "--execute", "8"], "chunk_te": ["--model", "chunk", "--temporal-ensemble", "0.01"],
            "act": ["--model", "act"], "diffusion": ["--model", "diffusion"], "diffusion_exec1": ["--model", "diffusion", "--execute", "1"],
            "bc_rnn_mimicgen": ["--preset", "mimicgen"], "bc_rnn": ["--model", "bc_rnn"]}
DATA = {"sources": "sources.hdf5", "generated": "demo.hdf5", "demo_noise": "demo_noise.hdf5"}
DEMOS_ROOT = Path(os.environ.get("ROBOZOO_DEMOS_ROOT", ROOT / "runs"))
#: the paper tasks' run folders, and any other generation run under DEMOS_ROOT (an ablation's, a larger count's)
RUNS = ({f"mg_{t}" for t in ("square", "stack", "pickplacecan", "lift")}
        | {f"dmg_{t}" for t in ("twoarmlift", "twoarmhandover", "twoarmtransport", "twoarmliftdex", "twoarmliftgr1")}
        | {p.name for p in DEMOS_ROOT.glob("*mg_*") if (p / "sources.hdf5").exists()})
TASKS = {f"{run.split('_', 1)[1]}_{data}": ["--demos", str(DEMOS_ROOT / run / name)]
         for run in sorted(RUNS) for data, name in DATA.items()}

if __name__ == "__main__":
    sweep("bc.py", VARIANTS, TASKS, description=__doc__.splitlines()[0], default_seeds=(0, 1),
          default_variants=["chunk"], step_label="gradient steps")
