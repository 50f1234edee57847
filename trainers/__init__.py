"""The loops that drive agents (torchrl.trainers' word): off-policy, offline pre-training, model-based.

- :class:`Updater` (:mod:`~robozoo.trainers.update`): one update step of any
  :class:`robozoo.agents.RobozooLoss`: ``G`` critic steps, Polyak targets, the actor and
  temperature steps, Adam.
- :class:`Trainer` (:mod:`~robozoo.trainers.off_policy`): the one off-policy loop (act,
  store, update, evaluate, checkpoint, resume).
- :class:`Collection` (:mod:`~robozoo.trainers.collection`): the Trainer's env steps from
  torchrl's multiprocess / Ray collectors (``--collector multiprocess|ray``).
- :func:`pretrain` (:mod:`~robozoo.trainers.offline`): the offline phase on demos.
- :func:`model_based_online` (:mod:`~robozoo.trainers.model_based`): plan / act / refit.
- :func:`collect_planner_dataset`, :func:`distill_actor` (:mod:`~robozoo.trainers.distill`):
  MBRL+AN, an actor regressed on a planner's actions.
- :class:`OffPolicyRun` (:mod:`~robozoo.trainers.recipe`): an off-policy run from a recipe's config.
"""

from .update import Updater, metric_names, soft_update_, tune_malloc
from .off_policy import Trainer
from .collection import COLLECTORS, Collection
from .offline import pretrain
from .model_based import MODEL_KEYS, TimedPolicy, log_and_checkpoint, model_based_online, model_rows
from .distill import DistillResult, collect_planner_dataset, distill_actor, planner_labels
from .recipe import OffPolicyConfig, OffPolicyRun

__all__ = ["Updater", "metric_names", "soft_update_", "tune_malloc", "Trainer", "COLLECTORS", "Collection", "pretrain", "MODEL_KEYS", "TimedPolicy", "model_rows",
           "model_based_online", "log_and_checkpoint", "DistillResult", "collect_planner_dataset", "distill_actor", "planner_labels",
           "OffPolicyConfig", "OffPolicyRun"]
