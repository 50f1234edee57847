"""MT3's geometric retrieval: embed each candidate demo's object cloud, pick the most similar.

MT3 ranks the demos the language filter kept by the cosine similarity of point-cloud
embeddings (5 mm voxels, centred clouds). Two encoders here, so the gain from learning can be
measured:

- :func:`distance_histogram`: a fixed descriptor, the D2 shape distribution (Osada et al.
  2002): the histogram of distances between random point pairs, in metres (size matters: a
  small mug is not a large one).
- :class:`PointNetEncoder`: PointNet (Qi et al. 2017: a shared per-point MLP and a max-pool,
  so the embedding ignores point order) trained here as a reconstruction autoencoder with a
  Chamfer loss on the generated objects (:func:`train_autoencoder`); no weights are downloaded.

:func:`retrieve` returns the most similar library entry by cosine similarity.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from .pose import voxel_downsample

__all__ = ["PointNetEncoder", "chamfer", "distance_histogram", "prepare_cloud", "retrieve", "train_autoencoder"]


def prepare_cloud(points: np.ndarray, *, voxel: float = 0.005, num_points: int = 256,
                  rng: np.random.Generator | None = None) -> np.ndarray:
    """MT3's input: downsampled at ``voxel``, centred on its centroid, resampled to ``num_points``."""
    cloud = voxel_downsample(points, voxel)
    cloud = cloud - cloud.mean(0)
    rng = rng if rng is not None else np.random.default_rng(0)
    idx = rng.choice(len(cloud), num_points, replace=len(cloud) < num_points)
    return cloud[idx]


def distance_histogram(points: np.ndarray, *, bins: int = 32, max_distance: float = 0.3, pairs: int = 8192,
                       rng: np.random.Generator | None = None) -> np.ndarray:
    """The D2 descriptor ``[bins]``: histogram of ``|p_i − p_j|`` over random pairs, in [0, ``max_distance``] m, summing to 1."""
    points = np.asarray(points, dtype=np.float64)
    rng = rng if rng is not None else np.random.default_rng(0)
    i, j = rng.integers(len(points), size=(2, pairs))
    d = np.linalg.norm(points[i] - points[j], axis=1)
    h, _ = np.histogram(np.minimum(d, max_distance), bins=bins, range=(0.0, max_distance))
    return h / max(h.sum(), 1)


class PointNetEncoder(nn.Module):
    """PointNet embedding ``[B, N, 3] -> [B, D]`` and a point decoder ``[B, D] -> [B, M, 3]`` (for training).

    Args:
        embedding: ``D``.
        widths: the shared per-point MLP's widths (PointNet: 64, 128, 1024; smaller here).
        decoder_points: ``M``, points the autoencoder's decoder emits.
    """

    def __init__(self, embedding: int = 128, widths: tuple[int, ...] = (64, 128, 256), decoder_points: int = 256):
        super().__init__()
        layers, d = [], 3
        for w in widths:
            layers += [nn.Linear(d, w), nn.ReLU()]
            d = w
        self.point_mlp = nn.Sequential(*layers)
        self.project = nn.Linear(d, embedding)
        self.decoder = nn.Sequential(nn.Linear(embedding, 256), nn.ReLU(), nn.Linear(256, 3 * decoder_points))
        self.decoder_points = decoder_points

    def forward(self, points: Tensor) -> Tensor:
        """``[B, N, 3]`` centred clouds (m) -> ``[B, D]`` embeddings (max over points: order-invariant)."""
        return self.project(self.point_mlp(points * 10.0).max(-2).values)  # ×10: decimetres, inputs of order 1

    def decode(self, z: Tensor) -> Tensor:
        return self.decoder(z).unflatten(-1, (self.decoder_points, 3)) / 10.0


def chamfer(a: Tensor, b: Tensor) -> Tensor:
    """Symmetric Chamfer distance between ``[B, N, 3]`` and ``[B, M, 3]``: mean squared nearest-neighbour distance both ways."""
    d = torch.cdist(a, b).square()
    return d.min(-1).values.mean(-1) + d.min(-2).values.mean(-1)


def train_autoencoder(encoder: PointNetEncoder, clouds: np.ndarray, *, steps: int = 500, batch_size: int = 16,
                      lr: float = 1e-3, seed: int = 0) -> list[float]:
    """Train ``encoder`` (and its decoder) to reconstruct ``clouds`` ``[K, N, 3]`` (Chamfer loss); returns the losses."""
    g = torch.Generator().manual_seed(seed)
    data = torch.as_tensor(clouds, dtype=torch.float32)
    opt = torch.optim.Adam(encoder.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        batch = data[torch.randint(len(data), (batch_size,), generator=g)]
        loss = chamfer(encoder.decode(encoder(batch)), batch).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


def retrieve(query: np.ndarray | Tensor, library: np.ndarray | Tensor) -> tuple[int, np.ndarray]:
    """The library row most cosine-similar to ``query`` ``[D]`` (``library`` ``[K, D]``), and every similarity."""
    q = torch.as_tensor(np.asarray(query, dtype=np.float32)).reshape(-1)
    lib = torch.as_tensor(np.asarray(library, dtype=np.float32))
    if lib.dim() != 2 or lib.shape[1] != q.shape[0] or lib.shape[0] == 0:
        raise ValueError(f"retrieve: library must be [K >= 1, {q.shape[0]}], got {list(lib.shape)}")
    sim = torch.nn.functional.cosine_similarity(lib, q[None], dim=-1).numpy()
    return int(sim.argmax()), sim
