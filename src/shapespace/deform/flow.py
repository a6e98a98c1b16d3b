"""Mesh deformation by flow advection (paper section 5.1, supplement A.7 and B).

A latent path gives corresponding point clouds S_0..S_T (G along the path). Every mesh vertex
moves by ``v_{t+1} = v_t + RBF_t(v_t)``, where RBF_t interpolates the step displacements
f_t = S_{t+1} - S_t from the points of S_t with a smoothing thin-plate spline with a degree-1
polynomial (the supplement's block system [A + lambda I, P; P^T, 0] [w; c] = [f; 0],
A_ij = phi(|s_i - s_j|), phi(r) = r^2 log r, P = [1, s]): exactly what
``scipy.interpolate.RBFInterpolator(kernel="thin_plate_spline", smoothing=lambda, degree=1)``
computes (a test checks it).

Speed. The exact flow costs, per step, one dense (N+4)-system solve and an (V x N) kernel
evaluation. ``FlowConfig`` has two approximations, measured in ``benchmarks/bench_deform.py``:

- ``centers``: center each step's spline on a farthest-point subset of the N cloud points,
  still fitted to all N displacements (``tps_fit_subset``): the smoothing spline is smooth at
  the scale of the cloud, so a few hundred centers carry it;
- ``group``: integrate on every g-th cloud: steps t..t+g-1 share the centers of step t (the
  cloud moves little in g steps), and since a fit is linear in its values their g splines sum
  to one spline of S_{t+g} - S_t, fitted and evaluated once: an Euler step g times longer.

Shapes: V mesh vertices, N cloud points, T steps, M centers.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np
import torch
from scipy.interpolate import RBFInterpolator
from tqdm.auto import tqdm

from shapespace.deform.detail import cached_system
from shapespace.deform.detail import solve as detail_solve
from shapespace.devices import device_problem, usable_device
from shapespace.geometry import farthest_point_sampling
from shapespace.runtime import checkpoint
from shapespace.store.schema import check_fields, option


@dataclass
class FlowConfig:
    """Defaults: the fast flow (subset centers, grouped steps). ``benchmarks/bench_deform.py``
    prints its steps per second beside scipy's and its distance from the exact flow
    (``FlowConfig.exact()``); docs/benchmarks.md has a run."""

    # What defines a space's deformations (the switch stage computes its switch points with
    # them): the paper uses lambda = 15, 50 and 15 for its three spaces; beyond 10^6 the spline
    # is affine to float precision. Centers: a dense (M+4)^2 system per step, 4096 is 134 MB.
    smoothing: float = option(15.0, lo=0, hi=1e6, flag="--smoothing", help="RBF smoothing lambda of the flow")
    centers: int = option(256, lo=0, hi=4096,
                          help="farthest-point subset of the cloud as spline centers (0: all points, exact)")
    group: int = option(6, lo=1, hi=1000, help="flow steps sharing one set of centers and one evaluation (1: exact)")
    dtype: str = option("float32", choices=("float32", "float64"), help="precision of the flow's solves")
    # How a space is shown (``display``: in no stage's hash, so changing them reruns nothing).
    # Where the flow runs (results come back where the vertices came from). Stages given a
    # generator (switch points, ``deform_between``) run a "cpu" flow on the generator's CUDA
    # device instead (``flow_for``), so ``--device cuda`` reaches them.
    device: str = option("cpu", display=True, cli=False, help="torch device of the flow")
    # detail-preserving flow (deform/detail.py, off by default): every computed step's positions
    # become soft targets of an as-rigid-as-possible solve on the mesh (needs ``advect(faces=)``)
    preserve_detail: bool = option(False, display=True, flag="--preserve-detail",
                                   help="keep the mesh's local shape (thin parts, detail) while it follows the "
                                        "flow: an as-rigid-as-possible solve with the flow's positions as soft "
                                        "targets (slower)")
    detail_scale: float = option(0.1, lo=0, hi=1, above=True, display=True,
                                 help="detail kept below this fraction of the bounding-box diagonal")
    detail_iterations: int = option(4, lo=0, hi=100, display=True,
                                    help="local/global ARAP iterations per computed step")

    def __post_init__(self):
        check_fields(self)
        problem = device_problem(self.device)  # spelling; whether it exists: where it is used
        if problem:
            raise ValueError(f"Flow device {problem}")

    @classmethod
    def exact(cls, smoothing: float = 15.0) -> "FlowConfig":
        """One exact smoothing-TPS solve per step on all points, in float64 (scipy's result)."""
        return cls(smoothing=smoothing, centers=0, group=1, dtype="float64")


@dataclass
class TPS:
    """A fitted thin-plate spline: centers (M, 3), weights (M, D), affine (4, D)."""

    centers: torch.Tensor
    weights: torch.Tensor
    affine: torch.Tensor

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return tps_eval(self, x)


def tps_kernel(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """phi(|x_i - y_j|) = r^2 log r for (P, 3), (M, 3) -> (P, M); 0 at r = 0."""
    # |x|^2 + |y|^2 - 2 x.y in one fused pass (memory-bound: the (P, M) matrix is the cost)
    # (clamped to the smallest normal number, not 0: there d2 log d2 is ~1e-36, not 0 * -inf)
    d2 = torch.addmm(x.square().sum(-1)[:, None] + y.square().sum(-1)[None, :], x, y.T,
                     alpha=-2.0).clamp_min_(torch.finfo(x.dtype).tiny)
    # r^2 log r = 0.5 d2 log d2, as log then multiply (a fraction of xlogy's cost on a CPU)
    return d2.log().mul_(d2).mul_(0.5)


def _poly(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([torch.ones_like(x[:, :1]), x], dim=1)  # (P, 4)


def tps_fit_many(centers: torch.Tensor, values: torch.Tensor, smoothing: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Smoothing TPS fits sharing centers (M, 3) for values (M, D): weights (M, D), affine (4, D).

    Solves [[A + smoothing I, P], [P^T, 0]] [w; c] = [values; 0] in one dense solve (D
    right-hand sides share the factorisation)."""
    M = centers.shape[0]
    A = tps_kernel(centers, centers)
    A.diagonal().add_(smoothing)
    P = _poly(centers)
    lhs = torch.zeros(M + 4, M + 4, dtype=centers.dtype, device=centers.device)
    lhs[:M, :M] = A
    lhs[:M, M:] = P
    lhs[M:, :M] = P.T
    rhs = torch.zeros(M + 4, values.shape[1], dtype=centers.dtype, device=centers.device)
    rhs[:M] = values
    sol = torch.linalg.solve(lhs, rhs)
    return sol[:M], sol[M:]


def tps_fit_subset(centers: torch.Tensor, points: torch.Tensor, values: torch.Tensor,
                   smoothing: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The smoothing TPS of (N, D) values at (N, 3) points, restricted to M < N centers (M, 3).

    Minimises the exact fit's objective, sum_i |values_i - s(points_i)|^2 + smoothing * w^T A w
    with P_c^T w = 0, over splines centered on the subset only (a regression spline): all N
    values still count, so it stays close to the exact spline. Solved in float64 (the normal
    equations square the condition number); returns weights (M, D), affine (4, D).
    """
    M = centers.shape[0]
    c64, p64, v64 = centers.double(), points.double(), values.double()
    K = tps_kernel(p64, c64)  # (N, M)
    Pn, Pc = _poly(p64), _poly(c64)
    n = M + 8
    lhs = torch.zeros(n, n, dtype=torch.float64, device=centers.device)
    lhs[:M, :M] = K.T @ K + smoothing * tps_kernel(c64, c64)
    lhs[:M, M:M + 4] = K.T @ Pn
    lhs[M:M + 4, :M] = Pn.T @ K
    lhs[M:M + 4, M:M + 4] = Pn.T @ Pn
    lhs[:M, M + 4:] = Pc
    lhs[M + 4:, :M] = Pc.T
    rhs = torch.zeros(n, values.shape[1], dtype=torch.float64, device=centers.device)
    rhs[:M] = K.T @ v64
    rhs[M:M + 4] = Pn.T @ v64
    sol = torch.linalg.solve(lhs, rhs)
    return sol[:M].to(centers.dtype), sol[M:M + 4].to(centers.dtype)


def tps_fit(centers, values, smoothing: float = 0.0) -> TPS:
    """Fit a smoothing thin-plate spline: centers (M, 3), values (M, D) (numpy or torch)."""
    c = torch.as_tensor(centers)
    v = torch.as_tensor(values, dtype=c.dtype, device=c.device)
    if v.dim() == 1:
        v = v[:, None]
    if c.dim() != 2 or c.shape[1] != 3 or v.shape[0] != c.shape[0]:
        raise ValueError(f"need centers (M, 3) and values (M, D), got {tuple(c.shape)}, {tuple(v.shape)}")
    w, a = tps_fit_many(c, v, smoothing)
    return TPS(c, w, a)


def tps_eval(tps: TPS, x, chunk: int = 2048) -> torch.Tensor:
    """Evaluate a fitted spline at (P, 3) points -> (P, D); chunked over P (memory O(chunk * M)).
    The chunk keeps a (chunk, M) kernel block in the CPU's cache through its four passes
    (distances, log, scale, product); bench_explorer.py's server move time shows the effect."""
    x = torch.as_tensor(x, dtype=tps.centers.dtype, device=tps.centers.device)
    out = []
    for s in range(0, x.shape[0], chunk):
        xs = x[s:s + chunk]
        out.append(tps_kernel(xs, tps.centers) @ tps.weights + _poly(xs) @ tps.affine)
    return torch.cat(out) if out else x.new_zeros((0, tps.weights.shape[1]))


def advect(vertices, clouds, config: FlowConfig | None = None, return_frames: bool = True,
           progress: bool = False, center_idx: torch.Tensor | None = None, faces=None, rest=None) -> torch.Tensor:
    """Move mesh vertices (V, 3) along corresponding clouds (T+1, N, 3) by the RBF flow.

    Returns (T+1, V, 3) vertex positions per step (frame 0 = the input), or with
    ``return_frames=False`` only the final (V, 3). With ``group = g`` the frames are computed
    every g steps and linearly interpolated in between. ``center_idx`` (M,): the cloud points
    to center the splines on (default: a farthest-point subset of clouds[0]; callers that
    advect many short paths through corresponding clouds pass one subset for all).

    The flow runs on ``config.device``; the result comes back where the vertices came from:
    on the device of a ``vertices`` tensor, on the CPU for numpy vertices (so callers that
    write, render or serve the frames never hold CUDA tensors).

    ``config.preserve_detail``: each computed step's flow positions are the soft targets of the
    detail solve (``detail.solve``) of the mesh ``faces`` (F, 3) with rest positions ``rest``
    (V, 3) (default: the input vertices; a walk's segment passes its landmark's own mesh); the
    flow itself runs on as before, so a frame is a function of the flow's frame. Without
    ``faces`` it warns and returns the plain flow.
    """
    cfg = config or FlowConfig()
    dtype = getattr(torch, cfg.dtype)
    dev = torch.device(usable_device(cfg.device))  # a space made on a GPU shows on a laptop's CPU
    out_dev = vertices.device if torch.is_tensor(vertices) else torch.device("cpu")
    v = torch.as_tensor(vertices).to(dev, dtype).clone()
    S = torch.as_tensor(clouds).to(dev, dtype)
    if v.dim() != 2 or v.shape[1] != 3 or S.dim() != 3 or S.shape[2] != 3 or S.shape[0] < 1:
        raise ValueError(f"need vertices (V, 3) and clouds (T+1, N, 3), got {tuple(v.shape)}, {tuple(S.shape)}")
    T, N = S.shape[0] - 1, S.shape[1]
    g = max(1, int(cfg.group))
    idx = None
    if center_idx is not None and 0 < cfg.centers < N:
        idx = torch.as_tensor(center_idx).to(dev)
    elif 0 < cfg.centers < N:
        # one subset for the whole path: the points correspond, so it stays well spread
        idx = farthest_point_sampling(S[0].float(), cfg.centers, start=0).to(dev)
    detail = _detail_system(cfg, vertices if rest is None else rest, faces)
    shown = v  # the last shown (detail-preserved) computed frame
    frames = [v.clone()] if return_frames else None
    for t in tqdm(range(0, T, g), desc="deforming", disable=not progress, leave=False):
        checkpoint()  # a cancelled job (the explorer's client went away) stops here
        e = min(t + g, T)
        disp = S[e] - S[t]  # the g steps' flows summed
        if idx is None:
            c = S[t]
            w, a = tps_fit_many(c, disp, cfg.smoothing)
        else:
            c = S[t, idx]
            w, a = tps_fit_subset(c, S[t], disp, cfg.smoothing)
        step = tps_eval(TPS(c, w, a), v)
        if detail is not None:
            new = _detail_solve(detail, cfg, v + step) if (return_frames or e == T) else v + step
            step_shown = new - shown
        else:
            new, step_shown = v + step, step
        if return_frames:
            for j in range(1, e - t + 1):  # in-between frames: linear along the grouped step
                frames.append(shown + step_shown * (j / (e - t)))
        v = v + step
        shown = new
    if return_frames:
        return torch.stack(frames).to(out_dev)
    return shown.to(out_dev)


def _detail_system(cfg: FlowConfig, rest, faces):
    """The prefactored detail solve of (rest, faces) when ``cfg.preserve_detail``, else None."""
    if not cfg.preserve_detail:
        return None
    if faces is None:
        warnings.warn("FlowConfig.preserve_detail needs advect(..., faces=F): running the plain flow",
                      RuntimeWarning, stacklevel=3)
        return None
    r = rest.detach().cpu().numpy() if torch.is_tensor(rest) else np.asarray(rest)
    f = faces.detach().cpu().numpy() if torch.is_tensor(faces) else np.asarray(faces)
    return cached_system(r, f, cfg.detail_scale)


def _detail_solve(system, cfg: FlowConfig, y: torch.Tensor) -> torch.Tensor:
    x = detail_solve(system, y.detach().cpu().numpy(), cfg.detail_iterations)
    return torch.from_numpy(x).to(y.device, y.dtype)


def flow_for(generator, flow: FlowConfig | None = None) -> FlowConfig:
    """``flow`` (default ``FlowConfig()``) as a stage driven by ``generator`` runs it: on the
    generator's device when the generator is on CUDA and the flow names the CPU (every stored
    space config does: the device is no part of a space's identity, and a space built on a GPU
    opens on a laptop); any other device the flow names is kept."""
    flow = flow or FlowConfig()
    dev = getattr(generator, "device", None)
    if dev is not None and torch.device(dev).type == "cuda" and flow.device == "cpu":
        return replace(flow, device=str(dev))
    return flow


def scipy_flow(vertices: np.ndarray, clouds: np.ndarray, smoothing: float = 15.0) -> np.ndarray:
    """The reference: the same flow with scipy's RBFInterpolator per step -> final (V, 3)."""
    v = np.array(vertices, dtype=np.float64)
    for t in range(len(clouds) - 1):
        f = RBFInterpolator(clouds[t], clouds[t + 1] - clouds[t], kernel="thin_plate_spline",
                            smoothing=smoothing, degree=1)
        v = v + f(v)
    return v
