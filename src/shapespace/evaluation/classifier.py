"""A small PointNet classifier of the procedural shapes, for Frechet distances between shape sets.

The evaluation (paper table 1) compares deformed shapes with the collection in the feature
space of a point-cloud classifier. Ours is trained on the embedded procedural families with
labels ``category:style`` (chair leg style, table base style, airplane engine layout), so its
features separate structure within a category, not only categories. Weights ship in
``evaluation/weights/pointnet_classifier.pt`` (trained by ``scripts/train_classifier.py``) and are
saved and loaded as a plain state dict (``torch.load(weights_only=True)``, no pickled code).

Shapes: B clouds, N points (any N), C classes, D feature width.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from shapespace.errors import InputError
from shapespace.geometry import sample_surface
from shapespace.options import MAX_SHAPES
from shapespace.shapes import CATEGORIES, generate
from shapespace.store.atomic import write_bytes
from shapespace.store.schema import MAX_ITERATIONS, MAX_POINTS, MAX_SEED, check_fields, option

WEIGHTS = Path(__file__).resolve().parent / "weights" / "pointnet_classifier.pt"
STYLE_KEY = {"chair": "leg_style", "table": "base_style", "airplane": "engine_layout"}


def shape_label(shape) -> str:
    """'category:style' of a procedural shape."""
    return f"{shape.category}:{shape.params[STYLE_KEY[shape.category]]}"


class PointNetClassifier(nn.Module):
    """(B, N, 3) -> logits (B, C); ``features`` gives the (B, D) max-pooled global feature."""

    def __init__(self, classes: list[str], width: int = 256):
        super().__init__()
        self.classes = list(classes)
        self.width = int(width)
        self.point_mlp = nn.Sequential(
            nn.Conv1d(3, 64, 1), nn.BatchNorm1d(64), nn.ReLU(), nn.Conv1d(64, 128, 1), nn.BatchNorm1d(128), nn.ReLU(),
            nn.Conv1d(128, width, 1), nn.BatchNorm1d(width), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(width, 128), nn.ReLU(), nn.Dropout(0.3), nn.Linear(128, len(classes)))

    def features(self, pts: torch.Tensor) -> torch.Tensor:
        return self.point_mlp(pts.transpose(1, 2)).max(dim=2).values

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(pts))


@dataclass
class ClassifierTrainConfig:
    """The classifier's training (``scripts/train_classifier.py``), each setting declared with its
    bounds (``option``): the training shapes' seeds are 0.. per category, the held-out ones
    1 000 000.., so the two sets never share a shape."""

    shapes_per_category: int = option(400, lo=1, hi=MAX_SHAPES, help="training shapes per procedural family")
    points: int = option(1024, lo=1, hi=MAX_POINTS, help="surface samples per shape")
    steps: int = option(1500, lo=1, hi=MAX_ITERATIONS, help="training steps")
    batch_size: int = option(32, lo=1, hi=4096, help="shapes per step")
    # Adam's steps past 1 diverge at once
    lr: float = option(1e-3, lo=0, hi=1, above=True, help="Adam step")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the weights, the batches and the surface samples")
    held_out: int = option(60, lo=1, hi=MAX_SHAPES, help="held-out shapes per family (seeds from 1 000 000)")

    def __post_init__(self):
        check_fields(self)


def _dataset(n: int, start_seed: int, points: int, seed: int) -> tuple[np.ndarray, list[str]]:
    """n shapes per category from seed ``start_seed`` on: clouds (B, points, 3) float32, labels (B,)."""
    clouds, labels = [], []
    for cat in CATEGORIES:
        for i in range(n):
            s = generate(cat, start_seed + i)
            clouds.append(sample_surface(s.vertices, s.faces, points, seed=seed + i).astype(np.float32))
            labels.append(shape_label(s))
    return np.stack(clouds), labels


def train_classifier(config: ClassifierTrainConfig | None = None, progress: bool = True) -> tuple[PointNetClassifier, dict]:
    """Train on the procedural families; returns the model (eval mode) and accuracy numbers."""
    cfg = config or ClassifierTrainConfig()
    torch.manual_seed(cfg.seed)
    x, y = _dataset(cfg.shapes_per_category, 0, cfg.points, cfg.seed)
    xt, yt = _dataset(cfg.held_out, 1_000_000, cfg.points, cfg.seed + 7)
    classes = sorted(set(y) | set(yt))
    yi = torch.tensor([classes.index(c) for c in y])
    yti = torch.tensor([classes.index(c) for c in yt])
    model = PointNetClassifier(classes)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    X = torch.from_numpy(x)
    g = torch.Generator().manual_seed(cfg.seed)
    for step in tqdm(range(cfg.steps), desc="training the classifier", disable=not progress):
        idx = torch.randint(0, len(X), (cfg.batch_size,), generator=g)
        pts = X[idx]
        # augmentation: small anisotropic scaling and jitter (the shapes are in a canonical frame)
        pts = pts * (1 + 0.1 * (torch.rand(len(idx), 1, 3, generator=g) - 0.5)) + 0.005 * torch.randn(pts.shape, generator=g)
        loss = nn.functional.cross_entropy(model(pts), yi[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        acc_train = float((model(X).argmax(1) == yi).float().mean())
        acc_test = float((model(torch.from_numpy(xt)).argmax(1) == yti).float().mean())
    return model, {"classes": classes, "train_accuracy": acc_train, "held_out_accuracy": acc_test,
                   "train_shapes": int(len(X)), "held_out_shapes": int(len(xt))}


def save_classifier(model: PointNetClassifier, path: str | Path = WEIGHTS, metadata: dict | None = None) -> None:
    """Write the model's classes, width and state dict (tensors and plain data only), atomically."""
    buf = io.BytesIO()
    torch.save({"format": "shapespace-classifier", "classes": model.classes, "width": model.width,
                "state_dict": model.state_dict(), "metadata": metadata or {}}, buf)
    write_bytes(path, buf.getvalue())


def load_classifier(path: str | Path = WEIGHTS) -> PointNetClassifier:
    """The classifier saved at ``path`` (default: the shipped weights), in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "classifier weights not found (train them with scripts/train_classifier.py)")
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
        model = PointNetClassifier(d["classes"], d["width"])
        model.load_state_dict(d["state_dict"])
    except Exception as e:
        raise InputError(path, f"not a shapespace classifier ({type(e).__name__})") from None
    return model.eval()


def features(model: PointNetClassifier, clouds) -> np.ndarray:
    """(B, N, 3) clouds -> (B, D) features (float64)."""
    with torch.no_grad():
        return model.features(torch.as_tensor(np.asarray(clouds), dtype=torch.float32)).double().numpy()


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Frechet distance between Gaussians fitted to feature sets a (n, D), b (m, D):
    |mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2)).

    The trace of (S_a S_b)^(1/2) is the sum of the square roots of the eigenvalues of the
    symmetric S_a^(1/2) S_b S_a^(1/2) (same spectrum), so two symmetric eigendecompositions give
    it exactly. A general matrix square root (scipy's ``sqrtm``) is not needed (on the NaN
    covariance of a one-sample set it never returned). NaN when a set has fewer than 2 samples
    (no covariance)."""
    a, b = np.atleast_2d(np.asarray(a, np.float64)), np.atleast_2d(np.asarray(b, np.float64))
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("frechet_distance: features contain NaN or inf")
    mu_a, mu_b = a.mean(0), b.mean(0)
    sa, sb = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    w, v = np.linalg.eigh(sa)
    # eigenvalues below round-off of the largest are zeros of a rank-deficient covariance
    w = np.where(w > 1e-10 * max(float(w.max()), 0.0), w, 0.0)
    root_a = (v * np.sqrt(w)) @ v.T
    inner = np.linalg.eigvalsh(root_a @ sb @ root_a)
    inner = np.where(inner > 1e-10 * max(float(inner.max()), 0.0), inner, 0.0)
    tr_covmean = float(np.sqrt(inner).sum())
    return float(((mu_a - mu_b) ** 2).sum() + np.trace(sa) + np.trace(sb) - 2 * tr_covmean)


__all__ = ["ClassifierTrainConfig", "PointNetClassifier", "features", "frechet_distance",
           "load_classifier", "save_classifier", "shape_label", "train_classifier"]
