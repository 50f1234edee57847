"""MT3's geometric retrieval: a fixed D2 descriptor and a PointNet autoencoder trained here, on generated shapes."""

import numpy as np
import pytest
import torch

from robozoo.collectors.retrieval.encoder import PointNetEncoder, distance_histogram, prepare_cloud, retrieve, train_autoencoder


def _shapes(rng, per_class):
    """Surface samples of boxes, cylinders, spheres and mugs (cylinder + handle) of random sizes."""
    def box(s, n=1500):
        p = rng.uniform(-1, 1, (n, 3))
        p[np.arange(n), rng.integers(3, size=n)] = rng.choice([-1, 1], n)
        return p * s

    def cyl(r, h, n=1500):
        th = rng.uniform(0, 2 * np.pi, n)
        return np.stack([r * np.cos(th), r * np.sin(th), rng.uniform(-h, h, n)], 1)

    def sphere(r, n=1500):
        v = rng.normal(size=(n, 3))
        return r * v / np.linalg.norm(v, axis=1, keepdims=True)

    def mug(r, h):
        return np.concatenate([cyl(r, h), rng.uniform([r, -0.005, -h / 2], [r + 0.03, 0.005, h / 2], (500, 3))])

    makers = {"box": lambda: box(rng.uniform(0.02, 0.05, 3)), "cylinder": lambda: cyl(*rng.uniform([0.02, 0.03], [0.05, 0.06])),
              "sphere": lambda: sphere(rng.uniform(0.02, 0.05)), "mug": lambda: mug(*rng.uniform([0.03, 0.035], [0.045, 0.05]))}
    return [(c, prepare_cloud(f(), num_points=128, rng=rng)) for c, f in makers.items() for _ in range(per_class)]


def _accuracy(embed, library, queries):
    lib = np.stack([embed(x) for _, x in library])
    return np.mean([library[retrieve(embed(x), lib)[0]][0] == c for c, x in queries])


def test_pointnet_trained_here_retrieves_the_class_of_unseen_instances():
    rng = np.random.default_rng(0)
    library, queries = _shapes(rng, 8), _shapes(rng, 4)
    d2 = _accuracy(distance_histogram, library, queries)
    torch.manual_seed(0)
    enc = PointNetEncoder(embedding=64, widths=(32, 64, 128), decoder_points=128)
    losses = train_autoencoder(enc, np.stack([x for _, x in library]), steps=300)
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])  # the reconstruction is learned
    with torch.no_grad():
        learned = _accuracy(lambda x: enc(torch.as_tensor(x, dtype=torch.float32)[None])[0].numpy(), library, queries)
    assert d2 > 0.25 and learned >= 0.75 and learned > d2, (d2, learned)  # chance: 0.25 (4 classes); here 0.5 and 0.875


def test_embeddings_ignore_point_order_and_retrieve_checks_shapes():
    rng = np.random.default_rng(1)
    x = torch.as_tensor(_shapes(rng, 1)[0][1], dtype=torch.float32)
    enc = PointNetEncoder(embedding=16, widths=(16,), decoder_points=8)
    assert torch.allclose(enc(x[None]), enc(x[torch.randperm(len(x))][None]), atol=1e-6)
    assert retrieve(np.array([1.0, 0.0]), np.array([[0.0, 1.0], [2.0, 0.1]]))[0] == 1
    with pytest.raises(ValueError, match="library must be"):
        retrieve(np.zeros(3), np.zeros((0, 3)))
