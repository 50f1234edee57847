"""ADQN learning sweep: ADQN vs DQN vs ANN (BC) vs pre-training only vs ADQN without priority, over seeds.

    python benchmarks/adqn_learning.py [--seeds 0 1 2] [--jobs 2] [--out DIR] [-- --total-env-steps 30000]

Every run is ``recipes/adqn.py`` as a user runs it, driven by ``learning_sweep.py`` (one
subprocess per run, resumable; arguments after ``--`` go to every run).

Variants (the ADQN paper's comparisons on the Kinova Gen3 reaching task):

======================  ============================================================
``adqn``                the recipe's defaults (pre-training, demos kept, prioritised, 10-step returns)
``dqn``                 ``--demos 0``: double DQN from scratch
``ann``                 ``--bc``: behaviour cloning on the demos
``pretrain_only``       ``--no-keep-demos``: pre-trained, demos dropped online
``adqn_no_priority``    ``--no-priority``: uniform replay
``adqn_1step``          ``--n-step 0``: one-step TD only (no DQfD n-step term)
``adqn_margin_demos``   ``--margin-over demos``: the margin averaged over demo rows (issue 18)
``adqn_share50``        ``--demo-share 0.5``: half of every batch from the demos, by priority (issue 18)
``adqn_share25``        ``--demo-share 0.25``: a quarter (Ape-X DQfD's demo ratio)
``adqn_margin10``       ``--lambda-margin 10``: ten times the margin's weight (issue 18)
``adqn_margin30``       ``--lambda-margin 30``
``adqn_margin10_demos`` ``--lambda-margin 10 --margin-over demos``: both margin changes at once
``adqn_margin30_1step`` ``--lambda-margin 30 --n-step 0``: without the n-step term's off-policy bias
``adqn_margin30_c2000`` ``--lambda-margin 30 --target-update-period 2000``: a 4x slower target
``adqn_margin30_r1``    ``--lambda-margin 30 --reward-scale 1``: Q 10x larger against the 0.8 margin
``adqn_margin30_r001``  ``--lambda-margin 30 --reward-scale 0.01``: Q 10x smaller against it
======================  ============================================================

Writes ``DIR/curves.png``, ``DIR/results.json`` and ``DIR/results.md`` (see ``learning_sweep.py``).
"""

from __future__ import annotations

from learning_sweep import sweep

VARIANTS = {"adqn": [], "dqn": ["--demos", "0"], "ann": ["--bc"], "pretrain_only": ["--no-keep-demos"],
            "adqn_no_priority": ["--no-priority"], "adqn_1step": ["--n-step", "0"],
            "adqn_margin_demos": ["--margin-over", "demos"],
            # a fixed demo share of every batch (issue 18): RLPD's symmetric split, Ape-X DQfD's 25 %
            "adqn_share50": ["--demo-share", "0.5"], "adqn_share25": ["--demo-share", "0.25"],
            "adqn_margin10": ["--lambda-margin", "10"], "adqn_margin30": ["--lambda-margin", "30"],
            "adqn_margin10_demos": ["--lambda-margin", "10", "--margin-over", "demos"],
            "adqn_margin30_1step": ["--lambda-margin", "30", "--n-step", "0"],
            "adqn_margin30_c2000": ["--lambda-margin", "30", "--target-update-period", "2000"],
            # the reward scale sets Q's size against the margin's 0.8 (issue 18)
            "adqn_margin30_r1": ["--lambda-margin", "30", "--reward-scale", "1"],
            "adqn_margin30_r001": ["--lambda-margin", "30", "--reward-scale", "0.01"]}
TASKS = {"kinova": []}  # the recipe's default task, zoo:kinova-reach (discrete)

if __name__ == "__main__":
    sweep("adqn.py", VARIANTS, TASKS, description=__doc__.splitlines()[0])
