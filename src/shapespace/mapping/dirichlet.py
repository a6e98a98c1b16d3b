"""The Dirichlet energy of generated point clouds on a finite-element mesh (paper 4.2, A.6).

For nodal latents Z (V, *S) on a P1 FEM, with Y_v = G(Z_v) the (N, 3) cloud at node v,

    E = sum_f area(f) mean_i ||J_f,i||_F^2 = (1/N) trace(Y^T K Y),

J_f,i the (3, 2) Jacobian on element f of the interpolant of the i-th generated point, K the
stiffness matrix. ``cloud_energy`` evaluates it for given clouds; ``ElementEnergy`` is the
torch version over (a subset of) the elements (the MLP solver's minibatches);
``NodalEnergy`` is E over the free nodes with the boundary fixed, and its exact gradient (the
nodal solver's objective). Both solvers of ``phi`` share these.

Shapes: V nodes, F elements, S latent shape, N template points, k template subset, U nodes used.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse.linalg import splu

from shapespace.generators.base import Generator, decode, graph_latents
from shapespace.mapping.fem import FEMesh, element_energy, stiffness_matrix
from shapespace.store.executors import Executor, gather, remote


def cloud_energy(fem: FEMesh, clouds) -> np.ndarray:
    """Per-element energy density mean_i ||J_f,i||_F^2 (F,) of nodal clouds (V, N, 3); the
    energy is ``(density * fem.area).sum()``."""
    c = np.asarray(clouds, dtype=np.float64)
    return element_energy(fem, c.reshape(len(c), -1)) / c.shape[1]


def decode_nodes(generator: Generator, z: torch.Tensor, kw: dict, chunk: int = 32) -> torch.Tensor:
    """G at (P, *S) nodal latents, ``chunk`` at a time (small chunks bound the activations'
    memory; larger ones are no faster on the CPU) -> (P, k, 3)."""
    if z.shape[0] == 0:
        k = len(kw["template_idx"]) if kw else generator.n_points
        return torch.zeros((0, k, 3), device=generator.device)
    return decode(generator, z, chunk, **kw)


def decode_on(executor: Executor | None, generator: Generator, z: torch.Tensor, chunk: int, kw: dict | None = None,
              chunks_per_task: int = 4) -> torch.Tensor:
    """``decode(generator, z, chunk)`` without a graph -> (P, k, 3) on the CPU: here, or with a
    remote ``executor`` (``store.executors.remote``) its chunks as the executor's tasks
    (``chunks_per_task`` each, on multiples of ``chunk``). Every chunk is the batch the decode
    here makes, so the values are the same (at the same torch thread count: a ``RayExecutor``'s
    ``threads``)."""
    kw = kw or {}
    if remote(executor) is None:
        with torch.no_grad():
            return decode(generator, z, chunk, **kw).cpu()
    step = max(1, chunk) * max(1, chunks_per_task)

    def task(s: int, e: int) -> dict:
        with torch.no_grad():
            return {"y": decode(generator, z[s:e], chunk, **kw).cpu()}

    parts = gather(executor, task, [(s, min(s + step, len(z))) for s in range(0, len(z), step)])
    return torch.cat([p["y"] for p in parts])


class ElementEnergy:
    """The Dirichlet energy of G over (a subset of) the FEM elements, as torch ops."""

    def __init__(self, fem: FEMesh, elements: np.ndarray | None = None):
        el = np.arange(len(fem.elements)) if elements is None else np.asarray(elements)
        self.el = torch.from_numpy(fem.elements[el])
        self.area = torch.from_numpy(fem.area[el]).float()
        self.grad = torch.from_numpy(fem.grad[el]).float()

    def __call__(self, Y: torch.Tensor) -> torch.Tensor:  # Y (V, k, 3) nodal clouds
        J = torch.einsum("fakc,fad->fkcd", Y[self.el.to(Y.device)], self.grad.to(Y.device))
        return (J.square().sum((-1, -2)).mean(-1) * self.area.to(Y.device)).sum()


def submesh(fem: FEMesh, el: np.ndarray) -> tuple[FEMesh, np.ndarray]:
    """The FEM restricted to elements ``el``, its nodes renumbered; and those nodes' (U,) indices
    in ``fem``."""
    used = np.unique(fem.elements[el])
    loc = -np.ones(fem.n_nodes, dtype=np.int64)
    loc[used] = np.arange(len(used))
    sub = FEMesh(fem.nodes[used], loc[fem.elements[el]], fem.facet[el], fem.landmark[used], fem.edge[used],
                 fem.edge_t[used], fem.edges, fem.area[el], fem.grad[el])
    return sub, used


def active_elements(fem: FEMesh) -> tuple[np.ndarray, np.ndarray]:
    """Elements touching a free node (the others' energy is fixed) and the nodes they use."""
    free = ~fem.boundary
    el = np.flatnonzero(free[fem.elements].any(axis=1))
    return el, np.unique(fem.elements[el])


class FacetBatches:
    """What an evaluation of ``NodalEnergy`` computes for one batch of whole facets, from its free
    latents alone: the fixed part (the generator, the boundary clouds, each facet's nodes and
    stiffness matrix) is the same for every evaluation of a level, so a ``RayExecutor`` gets it
    once (``Executor.share``) and each task only the batch's latents."""

    def __init__(self, generator: Generator, kw: dict, chunk: int, fused_rows: int, Y: np.ndarray, k: int,
                 facet_nodes: list, facet_free: list, facet_K: list):
        self.G, self.kw, self.chunk, self.fused_rows, self.Y, self.k = generator, kw, chunk, fused_rows, Y, k
        self.facet_nodes, self.facet_free, self.facet_K = facet_nodes, facet_free, facet_K

    def __call__(self, batch: list[int], z: torch.Tensor, need_grad: bool, cap: int) -> dict:
        """The facets ``batch`` at their free latents z (rows, *S), rows in the facets' order:
        energies (len(batch),) float64, the free nodes' clouds y (rows, 3k) float64 and, with
        ``need_grad``, dE/dz (rows, *S) float32 (see ``NodalEnergy.__call__``)."""
        dev = self.G.device
        z = z.to(dev)
        n_rows = len(z)
        n_fused = min(n_rows, cap) if need_grad and self.fused_rows > 0 else 0
        zf = z[:n_fused].requires_grad_(True)
        with torch.enable_grad():
            yf = self.G(zf, **self.kw) if n_fused else None
        with torch.no_grad():
            rest = decode_nodes(self.G, z[n_fused:], self.kw, self.chunk) if n_fused < n_rows else None
        y = torch.cat([t.detach() for t in (yf, rest) if t is not None]).cpu().double().numpy()
        y = y.reshape(n_rows, -1)
        dY = np.empty_like(y) if need_grad else None
        f = np.zeros(len(batch), dtype=np.float64)
        off = 0
        for bi, gi in enumerate(batch):
            loc, nodes, K = self.facet_free[gi], self.facet_nodes[gi], self.facet_K[gi]
            m = len(loc)
            Yf = self.Y[nodes]
            Yf[loc] = y[off:off + m]
            KY = K @ Yf
            f[bi] = float((Yf * KY).sum() / self.k)
            if need_grad:
                dY[off:off + m] = (2.0 / self.k) * KY[loc]
            off += m
        out = {"f": f, "y": y}
        if not need_grad:
            return out
        dYt = torch.from_numpy(dY).float().view(n_rows, self.k, 3).to(dev)
        grads = []
        if n_fused:
            (gz,) = torch.autograd.grad(yf, zf, dYt[:n_fused])
            grads.append(gz.cpu())
        del yf
        for s in range(n_fused, n_rows, self.chunk):
            zc = z[s:s + self.chunk].detach().requires_grad_(True)
            yc = self.G(zc, **self.kw)
            (gz,) = torch.autograd.grad(yc, zc, dYt[s:s + self.chunk])
            grads.append(gz.cpu())
        out["g"] = torch.cat(grads)
        return out


class NodalEnergy:
    """E(Z_free) on a FEM whose boundary nodes are fixed, split by Delaunay facet, with its exact
    gradient: the objective of the nodal solver, in the form ``optim.minimize_groups`` takes.

    Free nodes lie inside one facet and elements never cross a facet, so with the edges fixed E
    is a sum of independent per-facet energies E_f = (1/N) trace(Y_f^T K_f Y_f), Y_f (n_f, 3N)
    the clouds G(Z) at the nodes of facet f's elements that touch a free node, K_f their
    stiffness matrix. The groups are those facets; the rows of x are the free nodes, in
    ``free_nodes`` order. The boundary clouds are decoded once; an evaluation decodes only the
    free nodes of the facets asked for; the gradient is dE/dY = (2/N) K_f Y_f pulled back
    through G (see ``__call__``).

    idx: the (k,) template points E is a mean over (None: all N; a fixed subset is a
    deterministic estimate, decoded exactly: ``G(z, idx) == G(z)[:, idx]``).

    executor (``store.executors``): where the work that splits by facet runs when it is remote
    (a ``RayExecutor``): every evaluation's batches of facets are its tasks, one batch each, and
    the boundary clouds are decoded in its tasks. The batches are the ones this process would
    make and the results are applied in batch order, so every value is the same as here (at the
    tasks' torch thread count); only the decodes move, the optimiser stays here.
    """

    def __init__(self, generator: Generator, fem: FEMesh, z0: torch.Tensor, idx: torch.Tensor | None,
                 chunk: int = 32, fused_rows: int | None = None, executor: Executor | None = None):
        # the decode graphs kept at once: as many as the graph memory budget holds
        self.G, self.chunk = generator, chunk
        self.fused_rows = (graph_latents(generator, points=None if idx is None else len(idx))
                           if fused_rows is None else fused_rows)
        self.kw = {} if idx is None else {"template_idx": idx}
        free = ~fem.boundary
        el, used = active_elements(fem)
        sub, _ = submesh(fem, el)
        self.used = used
        K = sub.stiffness()
        f_loc = np.flatnonzero(free[used])
        b_loc = np.flatnonzero(~free[used])
        self.f_loc, self.b_loc = f_loc, b_loc
        self.free_nodes = used[f_loc]  # indices in fem
        self.K_ff = K[f_loc][:, f_loc].tocsc()
        self.precond = splu(self.K_ff)  # the stiffness of the free nodes: L-BFGS's initial inverse Hessian
        # the facets: their local node sets and stiffness matrices, and the facet of every free row
        self.facets = np.unique(sub.facet)
        row_of = -np.ones(len(used), dtype=np.int64)
        row_of[f_loc] = np.arange(len(f_loc))
        self.group = np.zeros(len(f_loc), dtype=np.int64)
        self.facet_nodes, self.facet_K, self.facet_rows, self.facet_free = [], [], [], []
        for gi, fct in enumerate(self.facets):
            m = sub.facet == fct
            nodes = np.unique(sub.elements[m])
            loc = -np.ones(len(used), dtype=np.int64)
            loc[nodes] = np.arange(len(nodes))
            self.facet_K.append(stiffness_matrix(sub.nodes[nodes], loc[sub.elements[m]], sub.area[m], sub.grad[m]))
            self.facet_nodes.append(nodes)
            r = row_of[nodes]
            self.facet_rows.append(r[r >= 0])  # its rows of x, and their places among its nodes
            self.facet_free.append(np.flatnonzero(r >= 0))
            self.group[r[r >= 0]] = gi
        zu = z0[torch.from_numpy(used)]
        self.executor = remote(executor)
        if self.executor is not None and len(b_loc):  # decode_nodes's chunks of 32, as tasks
            yb = decode_on(self.executor, generator, zu[torch.from_numpy(b_loc)].float(), 32, self.kw)
        else:
            with torch.no_grad():
                yb = decode_nodes(generator, zu[torch.from_numpy(b_loc)].float().to(generator.device), self.kw)
        self.k = yb.shape[1]
        self.Y = np.zeros((len(used), self.k * 3), dtype=np.float64)  # the latest cloud of every node
        self.Y[b_loc] = yb.cpu().double().numpy().reshape(len(b_loc), -1)
        self.x0 = zu[torch.from_numpy(f_loc)].double()
        self.evaluations = 0
        self.gradients = 0
        self.batches = FacetBatches(generator, self.kw, chunk, self.fused_rows, self.Y, self.k, self.facet_nodes,
                                    self.facet_free, self.facet_K)
        # remote: the fixed part goes to the workers once (the boundary rows of Y are all it reads)
        self._shared = self.executor.share(self.batches) if self.executor is not None else None

    @property
    def n_groups(self) -> int:
        return len(self.facets)

    def __call__(self, x: torch.Tensor, active: torch.Tensor, need_grad: bool):
        """Energies (n_groups,) of the facets in ``active`` at free latents x (F, *S) (the free
        rows of other facets are not decoded), and with ``need_grad`` dE/dx (F, *S).

        Facets are decoded together, whole, in batches of at most ``fused_rows`` free nodes with
        their graphs (at most that many graphs are kept: the memory bound; a larger facet fills a
        batch alone, and its nodes past the bound are decoded without a graph). A facet's energy
        and dE/dY follow from its own clouds (a free node's elements all lie in its facet), one
        backward pass through a batch's graphs gives their gradients, and nodes decoded without
        a graph are decoded again with one ``chunk`` latents at a time and pulled back (a second
        forward for them only). Without ``need_grad`` all is decoded ``chunk`` at a time."""
        self.evaluations += 1
        self.gradients += bool(need_grad)
        f = torch.zeros(self.n_groups, dtype=torch.float64)
        g = torch.zeros(x.shape, dtype=torch.float64) if need_grad else None
        act = np.asarray(active, dtype=np.int64).tolist()
        cap = max(1, self.fused_rows) if need_grad else 0
        batches: list[list[int]] = []
        n = 0
        for gi in act:  # whole facets, packed in order; one per batch when need_grad is off: all
            m = len(self.facet_rows[gi])
            if need_grad and batches and n + m <= cap:
                batches[-1].append(gi)
                n += m
            elif need_grad or not batches:
                batches.append([gi])
                n = m
            else:
                batches[-1].append(gi)
        rows_of = [np.concatenate([self.facet_rows[gi] for gi in batch]) for batch in batches]
        zs = [x[torch.from_numpy(rows)].float() for rows in rows_of]
        if self.executor is None:
            results = (self.batches(batch, z, need_grad, cap) for batch, z in zip(batches, zs))
        else:  # one task per batch; the results in batch order
            shared = self._shared  # (a closure over self could not travel: it holds the executor)

            def task(s: int, e: int) -> dict:
                return shared.get()(batches[s], zs[s], need_grad, cap)

            results = iter(gather(self.executor, task, [(i, i + 1) for i in range(len(batches))]))
        for batch, rows, res in zip(batches, rows_of, results):
            f[torch.tensor(batch, dtype=torch.long)] = torch.tensor(res["f"], dtype=torch.float64)  # (a copy)
            self.Y[self.f_loc[rows]] = res["y"]
            if need_grad:
                g[torch.from_numpy(rows)] = res["g"].double()
        return f, g

    def apply_precond(self, g: torch.Tensor) -> torch.Tensor:
        """K_ff^{-1} g for (F, *S) g (a sparse solve per latent coordinate)."""
        sol = self.precond.solve(g.reshape(len(g), -1).numpy())
        return torch.from_numpy(np.ascontiguousarray(sol)).view(g.shape)


__all__ = ["ElementEnergy", "NodalEnergy", "active_elements", "cloud_energy", "decode_nodes", "submesh"]
