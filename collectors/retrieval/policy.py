"""``MT3Policy``: MT3's alignment then interaction, each by retrieval (MT3) or by a learned BC head.

Per episode, from the reset's ``cloud`` (the reference object's segmented points) and the task
name (``policy.task``, set per task):

1. **language**: the library demos with the same skill and object classes
   (:func:`~.language.candidates`; a task no demo matches raises ``LookupError``);
2. **geometry**: the candidate whose cloud embedding is most cosine-similar to the live one
   (:func:`~.encoder.retrieve`; the PointNet autoencoder or the D2 histogram);
3. **pose**: Δ with Δ · demo cloud ≈ live cloud (:func:`~.pose.estimate_pose`, 4-DoF);
4. **alignment** (``alignment="ret"``): reach Δ · T_WE* by MT3's above-then-down path, or
   (``"bc"``) reach the bottleneck a :class:`BCAlignment` head predicts from the cloud;
5. **interaction** (``interaction="ret"``): replay the retrieved demo's end-effector-frame
   deltas open-loop from there, or (``"bc"``) run a closed-loop :class:`BCInteraction` head.

The four combinations are MT3's Ret-Ret, Ret-BC, BC-Ret and BC-BC; :class:`MonoBCPolicy` is
the monolithic multi-task BC over whole trajectories. ``policy.info`` keeps what each episode
retrieved and estimated (demo index and task id, Δ, ICP fit, seconds spent), for failure
analysis.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn

from ...envs.tabletop import DIRECTIONS, POS_SCALE, YAW_SCALE, action_towards, pose_yaw, topdown_pose
from .demo import MT3Demo, PlanFollower, alignment_waypoints, flip_gripper
from .encoder import PointNetEncoder, distance_histogram, prepare_cloud, retrieve, train_autoencoder
from .language import TEMPLATES, candidates, parse_task
from .pose import MIN_POINTS, estimate_pose, transfer_pose, voxel_downsample

__all__ = ["MT3Policy", "MonoBCPolicy", "BCAlignment", "BCInteraction", "CloudEncoder", "make_policy",
           "task_features", "train_bc_heads"]

_CLASSES = ("box", "mug", "bowl", "peg", "hole", "drawer")


def task_features(name: str) -> np.ndarray:
    """One-hots of a task name's skill, push direction, object class and receptacle class (the
    language conditioning the BC baselines get): ``[5 + 4 + 6 + 6]``."""
    t = parse_task(name)
    f = np.zeros(len(TEMPLATES) + len(DIRECTIONS) + 2 * len(_CLASSES), np.float32)
    f[list(TEMPLATES).index(t.skill)] = 1
    if t.direction:
        f[len(TEMPLATES) + list(DIRECTIONS).index(t.direction)] = 1
    o = len(TEMPLATES) + len(DIRECTIONS)
    if t.object_class in _CLASSES:
        f[o + _CLASSES.index(t.object_class)] = 1
    if t.other_class in _CLASSES:
        f[o + len(_CLASSES) + _CLASSES.index(t.other_class)] = 1
    return f


def live_cloud(td: TensorDictBase) -> np.ndarray:
    """The reset's segmented cloud ``[N, 3]``; a ValueError when the object is (nearly) out of view."""
    cloud = td.get("cloud")[td.get("cloud_valid")].double().cpu().numpy()
    voxels = len(voxel_downsample(cloud, 0.005)) if len(cloud) else 0
    if voxels < MIN_POINTS:
        raise ValueError(f"MT3: the object's point cloud has {len(cloud)} points in {voxels} 5 mm voxels (need "
                         f">= {MIN_POINTS}): "
                         "it is out of the camera's view or hidden; move the camera or the object and reset")
    return cloud


class CloudEncoder:
    """Embeds clouds for retrieval and for the BC heads: ``"pointnet"`` (a PointNet autoencoder
    trained on the library's clouds, :func:`~.encoder.train_autoencoder`) or ``"d2"`` (the fixed
    D2 histogram)."""

    def __init__(self, kind: str = "pointnet", clouds: Sequence[np.ndarray] = (), *, steps: int = 1500, seed: int = 0):
        if kind not in ("pointnet", "d2"):
            raise ValueError(f"CloudEncoder: kind must be 'pointnet' or 'd2', got {kind!r}")
        self.kind, self.net = kind, None
        if kind == "pointnet":
            if not len(clouds):
                raise ValueError("CloudEncoder('pointnet') needs the clouds to train on")
            torch.manual_seed(seed)
            self.net = PointNetEncoder()
            rng = np.random.default_rng(seed)
            train_autoencoder(self.net, np.stack([prepare_cloud(c, rng=rng) for c in clouds]), steps=steps, seed=seed)
            self.net.eval()

    @property
    def dim(self) -> int:
        return 128 if self.kind == "pointnet" else 32

    def __call__(self, cloud: np.ndarray) -> np.ndarray:
        if self.kind == "d2":
            return distance_histogram(voxel_downsample(cloud, 0.005)).astype(np.float32)
        with torch.no_grad():
            x = torch.as_tensor(prepare_cloud(cloud), dtype=torch.float32)[None]
            return self.net(x)[0].numpy()


def _mlp(n_in: int, n_out: int, hidden: int = 256) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, n_out))


def _local(B: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``T`` in the frame of ``B`` (both top-down): ``[x, y, z, yaw]``."""
    yaw_b = pose_yaw(B)
    c, s = np.cos(yaw_b), np.sin(yaw_b)
    d = T[:3, 3] - B[:3, 3]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2],
                     (pose_yaw(T) - yaw_b + np.pi) % (2 * np.pi) - np.pi])


def _from_local(B: np.ndarray, v: np.ndarray) -> np.ndarray:
    yaw_b = pose_yaw(B)
    c, s = np.cos(yaw_b), np.sin(yaw_b)
    return topdown_pose(B[:3, 3] + [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]], yaw_b + v[3])


class BCAlignment(nn.Module):
    """BC for alignment: the bottleneck from the cloud — ``[embedding, task features] ->
    [bottleneck − cloud centroid (3), sin 2ψ, cos 2ψ]`` (ψ the wrist yaw; 2ψ because a parallel
    gripper turned by π is the same grasp)."""

    def __init__(self, n_in: int):
        super().__init__()
        self.net = _mlp(n_in, 5)

    def forward(self, x):
        return self.net(x)

    @staticmethod
    def target(demo: MT3Demo) -> np.ndarray:
        B = demo.bottleneck
        psi = pose_yaw(B)
        return np.r_[B[:3, 3] - demo.cloud.mean(0), np.sin(2 * psi), np.cos(2 * psi)].astype(np.float32)

    def predict(self, x: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            y = self(torch.as_tensor(x)[None])[0].numpy().astype(np.float64)
        return topdown_pose(centroid + y[:3], 0.5 * np.arctan2(y[3], y[4]))


class BCInteraction(nn.Module):
    """BC for interaction, closed-loop from the bottleneck B: ``[command in B's frame (x, y, z,
    yaw), finger opening, gripper command, steps since B / 50, embedding, task features] ->
    [next command − command in B's frame (4, scaled to an action), gripper, end logit]``."""

    def __init__(self, n_in: int):
        super().__init__()
        self.net = _mlp(n_in, 6)

    def forward(self, x):
        return self.net(x)


def _interaction_rows(demo: MT3Demo, feats: np.ndarray):
    """Inputs and targets of :class:`BCInteraction` along a demo's interaction."""
    poses, grip, obs = demo.meta["target_poses"], demo.meta["gripper_commands"], demo.meta["observations"]
    b = demo.meta["bottleneck_index"]
    B = poses[b]
    X, Y = [], []
    for t in range(b, len(poses) - 1):
        here, nxt = _local(B, poses[t]), _local(B, poses[t + 1])
        X.append(np.r_[here, obs[min(t, len(obs) - 1)][5], grip[t], (t - b) / 50.0, feats])
        step = (nxt - here) / [POS_SCALE, POS_SCALE, POS_SCALE, YAW_SCALE]
        Y.append(np.r_[step, grip[t + 1], float(t + 1 == len(poses) - 1)])
    return X, Y


def _fit(net: nn.Module, X: np.ndarray, Y: np.ndarray, loss_fn, *, steps: int, seed: int, batch: int = 256) -> float:
    g = torch.Generator().manual_seed(seed)
    X, Y = torch.as_tensor(np.asarray(X, np.float32)), torch.as_tensor(np.asarray(Y, np.float32))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(steps):
        i = torch.randint(len(X), (min(batch, len(X)),), generator=g)
        loss = loss_fn(net(X[i]), Y[i])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    net.eval()
    return float(loss.detach())


def _interaction_loss(pred, y):
    return (nn.functional.mse_loss(pred[:, :4], y[:, :4]) + nn.functional.binary_cross_entropy_with_logits(
        pred[:, 4], (y[:, 4] > 0).float()) + nn.functional.binary_cross_entropy_with_logits(pred[:, 5], y[:, 5]))


def train_bc_heads(library: Sequence[MT3Demo], encoder: CloudEncoder, *, steps: int = 3000, seed: int = 0,
                   which: Sequence[str] = ("alignment", "interaction")) -> dict[str, nn.Module]:
    """Fit :class:`BCAlignment` and/or :class:`BCInteraction` on the library's demos."""
    torch.manual_seed(seed)
    feats = [np.r_[encoder(d.cloud), task_features(d.task)] for d in library]
    heads = {}
    if "alignment" in which:
        heads["alignment"] = BCAlignment(len(feats[0]))
        _fit(heads["alignment"], feats, [BCAlignment.target(d) for d in library], nn.functional.mse_loss,
             steps=steps, seed=seed)
    if "interaction" in which:
        X, Y = [], []
        for d, f in zip(library, feats):
            x, y = _interaction_rows(d, f)
            X += x
            Y += y
        heads["interaction"] = BCInteraction(len(X[0]))
        _fit(heads["interaction"], X, Y, _interaction_loss, steps=steps, seed=seed)
    return heads


class MT3Policy(PlanFollower):
    """Alignment then interaction (module docstring). Set ``policy.task`` to the task name before
    each task's episodes.

    Args:
        library: the demos (:func:`~.library.read_library`).
        encoder: a :class:`CloudEncoder` (trained on the library's clouds if ``"pointnet"``).
        alignment, interaction: ``"ret"`` (MT3) or ``"bc"`` (then ``heads`` from :func:`train_bc_heads`).
        approach_height: the pre-approach pose's height above the bottleneck (m).
    """

    def __init__(self, library: Sequence[MT3Demo], encoder: CloudEncoder, *, alignment: str = "ret",
                 interaction: str = "ret", heads: dict | None = None, approach_height: float = 0.08):
        super().__init__()
        for name, v in (("alignment", alignment), ("interaction", interaction)):
            if v not in ("ret", "bc"):
                raise ValueError(f"MT3Policy: {name} must be 'ret' or 'bc', got {v!r}")
            if v == "bc" and (heads is None or name not in heads):
                raise ValueError(f"MT3Policy: {name}='bc' needs heads['{name}'] (train_bc_heads)")
        if not len(library):
            raise ValueError("MT3Policy: the demo library is empty")
        self.library, self.encoder, self.heads = list(library), encoder, heads or {}
        self.alignment, self.interaction, self.approach_height = alignment, interaction, approach_height
        self.names = [d.task for d in self.library]
        self.embeddings = np.stack([encoder(d.cloud) for d in self.library])
        self.task: str | None = None
        self.info: dict = {}
        self._align_len, self._bottleneck, self._feats = 0, None, None

    @property
    def steps_since_alignment(self) -> int:
        """Steps taken since the alignment's last waypoint (negative while aligning)."""
        return self._k - self._align_len

    def plan(self, td: TensorDictBase) -> tuple[np.ndarray, np.ndarray]:
        if self.task is None:
            raise ValueError("MT3Policy: set policy.task to the task name (e.g. 'pick up the mug') before an episode")
        t0 = time.perf_counter()
        cloud = live_cloud(td)
        idx = candidates(self.task, self.names)  # LookupError when no demo has the skill / classes
        emb = self.encoder(cloud)
        best, sim = retrieve(emb, self.embeddings[idx])
        demo = self.library[idx[best]]
        obs = td.get("observation").double().cpu().numpy()
        info = dict(demo=idx[best], demo_task_id=demo.meta.get("task_id"), similarity=float(sim[best]))
        if self.alignment == "ret" or self.interaction == "ret":
            est = estimate_pose(demo.cloud, cloud, prefer_yaw=0.0)
            info.update(delta=est.T, rmse=est.rmse, fitness=est.fitness)
        feats = np.r_[emb, task_features(self.task)].astype(np.float32)
        if self.alignment == "ret":
            B = transfer_pose(est.T, demo.bottleneck)
        else:
            B = self.heads["alignment"].predict(feats, cloud.mean(0))
        info["seconds"] = time.perf_counter() - t0
        if self.interaction == "ret":
            targets = flip_gripper(demo.interaction_targets(B))
            grips = demo.gripper > 0
        else:
            targets, grips = flip_gripper(B[None]), np.array([obs[10] > 0])
        align = alignment_waypoints(topdown_pose(obs[6:9], float(obs[9])), targets[0],
                                    approach_height=self.approach_height)
        self._align_len, self._bottleneck, self._feats = len(align), targets[0], feats
        info["bottleneck"] = targets[0]
        self.info = info
        close = np.r_[np.full(len(align), obs[10] > 0), grips[1:]]
        return np.concatenate([align, targets[1:]]), close

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.interaction == "ret" or self._poses is None or td.get("observation")[-1] == 0 or \
                self._k < self._align_len:
            return super().forward(td)
        # closed-loop BC interaction from the aligned bottleneck
        obs = td.get("observation").double().cpu().numpy()
        here = _local(self._bottleneck, topdown_pose(obs[6:9], float(obs[9])))
        steps = self._k - self._align_len + 1
        self._k += 1
        x = np.r_[here, obs[5], obs[10], steps / 50.0, self._feats].astype(np.float32)
        with torch.no_grad():
            y = self.heads["interaction"](torch.as_tensor(x)[None])[0].numpy().astype(np.float64)
        if y[5] > 0:  # the end head: hold where it is
            y[:4] = 0.0
        target = _from_local(self._bottleneck, here + y[:4] * [POS_SCALE, POS_SCALE, POS_SCALE, YAW_SCALE])
        return td.set("action", torch.from_numpy(action_towards(obs[6:9], float(obs[9]), target, bool(y[4] > 0))))


class MonoBCPolicy(nn.Module):
    """Monolithic multi-task BC: ``[observation (12), cloud centroid (3), embedding, task features]
    -> action (5)``, closed-loop over the whole episode (MT3's monolithic baseline)."""

    in_keys, out_keys = ["observation", "cloud", "cloud_valid"], ["action"]

    def __init__(self, encoder: CloudEncoder, n_in: int):
        super().__init__()
        self.encoder, self.net = encoder, _mlp(n_in, 5)
        self.task: str | None = None
        self._ctx = None

    @staticmethod
    def rows(demo: MT3Demo, encoder: CloudEncoder):
        ctx = np.r_[demo.cloud.mean(0), encoder(demo.cloud), task_features(demo.task)]
        X = [np.r_[o, ctx] for o in demo.meta["observations"]]
        return X, list(demo.meta["actions"])

    @classmethod
    def fit(cls, library: Sequence[MT3Demo], encoder: CloudEncoder, *, steps: int = 3000, seed: int = 0):
        torch.manual_seed(seed)
        X, Y = [], []
        for d in library:
            x, y = cls.rows(d, encoder)
            X += x
            Y += y
        policy = cls(encoder, len(X[0]))
        _fit(policy.net, X, Y, nn.functional.mse_loss, steps=steps, seed=seed)
        return policy

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get("observation").double().cpu().numpy()
        if obs[-1] == 0.0 or self._ctx is None:
            cloud = live_cloud(td)
            self._ctx = np.r_[cloud.mean(0), self.encoder(cloud), task_features(self.task)]
        x = torch.as_tensor(np.r_[obs, self._ctx].astype(np.float32))[None]
        with torch.no_grad():
            a = self.net(x)[0].clamp(-1, 1)
        return td.set("action", a)


def make_policy(method: str, library: Sequence[MT3Demo], *, encoder: str = "pointnet", encoder_steps: int = 1500,
                bc_steps: int = 3000, seed: int = 0):
    """The policy of ``method`` (``ret-ret``, ``ret-bc``, ``bc-ret``, ``bc-bc``, ``mono-bc``), its encoder and
    BC heads trained on ``library``."""
    if method not in ("ret-ret", "ret-bc", "bc-ret", "bc-bc", "mono-bc"):
        raise ValueError(f"make_policy: unknown method {method!r}; the methods are ret-ret, ret-bc, bc-ret, bc-bc, mono-bc")
    enc = CloudEncoder(encoder, [d.cloud for d in library], steps=encoder_steps, seed=seed)
    if method == "mono-bc":
        return MonoBCPolicy.fit(library, enc, steps=bc_steps, seed=seed)
    alignment, interaction = method.split("-")
    heads = train_bc_heads(library, enc, steps=bc_steps, seed=seed,
                           which=[n for n, v in (("alignment", alignment), ("interaction", interaction)) if v == "bc"])
    return MT3Policy(library, enc, alignment=alignment, interaction=interaction, heads=heads)
