"""Data-parallel training under ``torchrun``: the process group and the few collectives that
``train.py`` needs, as plain functions.

torchrun starts one process per device and sets ``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR`` and ``MASTER_PORT`` in each one's environment; :func:`init` joins the process
group from them (gloo on the CPU, nccl when training on CUDA). With ``WORLD_SIZE`` absent or 1
it creates nothing, and every other helper is then the identity or the single-process
expression itself, so a plain ``shapespace train-generator`` computes exactly what it did.

How a training step with W processes stays the single-process step (``Trainer.train_step``):

- every rank draws the whole global batch's randomness from the same (seed, step) generator
  and keeps its contiguous share of the rows (:func:`shard`), so together the ranks see exactly
  the batch one process would see, whatever W is;
- a rank's loss is the *sum* over its rows divided by the global batch size (:func:`batch_mean`),
  so the ranks' losses add up to the full-batch mean, and the sum of their gradients
  (:func:`sum_gradients`) is the full-batch gradient, also when W does not divide the batch;
- batch normalization (SP-GAN's generator and the GAN discriminator) normalizes with the
  global batch's statistics (:func:`sync_batchnorm`); per-rank statistics would train another
  model. Parameters then stay bitwise equal on all ranks (same summed gradient, same Adam).

Why not ``DistributedDataParallel``: it *averages* gradients (the full-batch gradient only for
equal shares), it renames the state dict (``module.``), it expects every parameter to get a
gradient in each backward (the GAN step freezes the discriminator for the generator's), and
torch's ``SyncBatchNorm`` refuses CPU tensors. One all-reduce of the flattened gradients after
``backward()`` does the same job here on gloo and nccl alike.
"""

from __future__ import annotations

import logging
import os
from typing import Callable, TypeVar

import torch
import torch.distributed as dist
from torch import nn

from shapespace.errors import InputError, ShapespaceError

log = logging.getLogger(__name__)

T = TypeVar("T")


# -- the process group ------------------------------------------------------------------------


def env_world_size() -> int:
    """``WORLD_SIZE`` as torchrun sets it; 1 when absent (a plain process)."""
    text = os.environ.get("WORLD_SIZE", "1")
    try:
        return int(text)
    except ValueError:
        raise InputError("WORLD_SIZE", f"not an integer ({text!r})") from None


def init(device: str) -> tuple[str, bool]:
    """Join torchrun's process group if torchrun started this process.

    Returns (the device this rank trains on, whether a group was created here: hand it to
    :func:`cleanup`). CUDA: one GPU per process, ``cuda:LOCAL_RANK`` (torchrun's
    ``--nproc-per-node N`` uses GPUs 0..N-1 of each machine) and nccl; otherwise gloo. A group
    the caller made already is used as it is.
    """
    if env_world_size() <= 1:
        return device, False  # no torchrun (or one process): nothing changes
    if not dist.is_available():
        # W processes training alone would race on the same output files
        raise InputError("torchrun", "this torch build has no torch.distributed; run one process")
    cuda = device.startswith("cuda")
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if device not in ("cuda", f"cuda:{local}"):
            log.warning("--device %s ignored under torchrun: process %d uses cuda:%d", device, local, local)
        device = f"cuda:{local}"
        torch.cuda.set_device(device)  # nccl's collectives run on the current device
    if dist.is_initialized():
        return device, False
    dist.init_process_group("nccl" if cuda else "gloo")  # env:// rendezvous from torchrun's variables
    log.info("process %d of %d (%s, %s)", dist.get_rank(), dist.get_world_size(), dist.get_backend(), device)
    return device, True


def cleanup(created: bool, finished: bool = True) -> None:
    """Leave the process group if :func:`init` created it.

    ``finished``: every rank got here without an error, so all wait for each other first. A rank
    that tore its gloo pairs down while process 0 was still writing the model aborted now and
    then in C++ ("terminate called without an active exception", 1 run in 15 of the tests'
    3-step run); after a barrier no rank has any exchange left in flight. After an error the
    barrier is skipped: the other ranks may never arrive.
    """
    if created and dist.is_initialized():
        if finished:
            dist.barrier()
        dist.destroy_process_group()


def active() -> bool:
    """True when training with more than one process."""
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def world_size() -> int:
    return dist.get_world_size() if active() else 1


def rank() -> int:
    return dist.get_rank() if active() else 0


def is_main() -> bool:
    """Rank 0: the only process that writes files, logs progress and shows progress bars."""
    return rank() == 0


# -- splitting the batch and adding the parts up -------------------------------------------------


def shard(n: int) -> slice:
    """This rank's rows of a global batch of ``n``: contiguous, in rank order, sizes differing by
    at most one (``slice(0, n)`` for one process). Needs n >= world_size() for non-empty shares."""
    w, r = world_size(), rank()
    return slice(n * r // w, n * (r + 1) // w)


def batch_mean(x: torch.Tensor, n: int) -> torch.Tensor:
    """This rank's part of the mean of a tensor whose first axis is the global batch of ``n``.

    x: (n_r, ...) this rank's rows -> scalar. Summed over the ranks it is the mean over all
    n * x[0].numel() elements; with all n rows here it is ``x.mean()``, the single-process
    expression itself (bit for bit).
    """
    if x.shape[0] == n:
        return x.mean()
    return x.sum() / (n * x[0].numel())


def sum_values(values: list[torch.Tensor]) -> list[float]:
    """Scalars (each rank's part, see :func:`batch_mean`) summed over the ranks -> floats: the
    full-batch values the loss log records. One process: ``[v.item() for v in values]``."""
    if not active():
        return [v.item() for v in values]
    t = torch.stack([v.detach() for v in values])  # (len(values),) on the training device
    dist.all_reduce(t)
    return t.tolist()


def sum_gradients(optimizer: torch.optim.Optimizer) -> None:
    """Replace the gradients of ``optimizer``'s parameters by their sum over the ranks (in place,
    before ``optimizer.step()``): with losses from :func:`batch_mean` the full-batch gradient.

    One all-reduce of all gradients flattened into a (total numel,) vector per call, not one per
    tensor. Every rank runs the same graph, so all have gradients for the same parameters."""
    if not active():
        return
    grads = [p.grad for g in optimizer.param_groups for p in g["params"] if p.grad is not None]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)  # the same bits on every rank, so the parameters stay identical
    for g, v in zip(grads, flat.split([g.numel() for g in grads])):
        g.copy_(v.view_as(g))


# -- rank 0 reads, everybody gets it -----------------------------------------------------------


def from_main(fn: Callable[[], T]) -> T:
    """``fn()`` run on rank 0 only (reading or building files), its result sent to every rank.

    Used for the training data and the saved state, so the other ranks need not see rank 0's
    disk (several machines) and all ranks start from the same bytes. The result travels pickled
    by ``broadcast_object_list``, between these processes only (no file is unpickled). If ``fn``
    raises on rank 0, every rank raises (an :class:`InputError` as the same InputError), so no
    rank waits for data that never comes. One process: just ``fn()``.
    """
    if not active():
        return fn()
    box: list = [None]
    if is_main():
        try:
            box[0] = ("ok", fn())
        except Exception as e:
            box[0] = ("error", _describe(e))
            dist.broadcast_object_list(box, src=0)
            raise
    dist.broadcast_object_list(box, src=0)
    status, value = box[0]
    if status == "error":
        raise _rebuild(value)
    return value


def _describe(e: Exception) -> tuple[str, ...]:
    if isinstance(e, InputError):
        return ("input", e.source, e.problem)
    if isinstance(e, ShapespaceError):
        return ("shapespace", str(e))
    return ("other", f"{type(e).__name__}: {e}")


def _rebuild(d: tuple[str, ...]) -> Exception:
    if d[0] == "input":
        return InputError(d[1], d[2])
    if d[0] == "shapespace":
        return ShapespaceError(d[1])
    return RuntimeError(f"process 0 failed: {d[1]}")


# -- batch normalization over the global batch ---------------------------------------------------


class _AllReduceSum(torch.autograd.Function):
    """Differentiable sum over the ranks. The backward sums the gradients too: a rank's input
    reaches every rank's loss through the shared statistics (as in torch's SyncBatchNorm)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        x = x.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(x)
        return x

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> torch.Tensor:
        g = g.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(g)
        return g


class GlobalBatchNorm(nn.modules.batchnorm._BatchNorm):
    """BatchNorm{1,2,3}d whose training statistics are those of the global batch (all ranks),
    on CPU and GPU. Same parameters, buffers and state dict as the BatchNorm it replaces; in
    eval mode, or without a process group, it is that BatchNorm."""

    def _check_input_dim(self, x: torch.Tensor) -> None:
        if x.dim() < 2:
            raise ValueError(f"expected at least 2D input (got {x.dim()}D input)")

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B_r, C, *) -> (B_r, C, *)
        if not (self.training and dist.is_available() and dist.is_initialized()):
            return super().forward(x)
        self._check_input_dim(x)
        dims = [0, *range(2, x.dim())]  # all but the channels
        shape = [1, -1] + [1] * (x.dim() - 2)
        # two passes (mean, then the centered squares), as exact as torch's own variance
        s = _AllReduceSum.apply(torch.cat([x.sum(dims), x.new_tensor([x.numel() // x.shape[1]])]))  # (C + 1,)
        count = s[-1].detach()
        mean = s[:-1] / count  # (C,)
        xc = x - mean.view(shape)
        var = _AllReduceSum.apply(xc.square().sum(dims)) / count  # (C,) biased, as used to normalize
        y = xc * torch.rsqrt(var + self.eps).view(shape)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
                # the running variance is unbiased, as torch's
                self.running_var.mul_(1 - m).add_(var.detach() * (count / (count - 1).clamp_min(1)), alpha=m)
        return y


def sync_batchnorm(module: nn.Module) -> nn.Module:
    """Replace (in place) every BatchNorm inside ``module`` by a :class:`GlobalBatchNorm` that
    shares its parameters and buffers: optimizers and state-dict keys are unaffected."""
    for name, child in module.named_children():
        if isinstance(child, nn.modules.batchnorm._BatchNorm) and not isinstance(child, GlobalBatchNorm):
            new = GlobalBatchNorm(child.num_features, child.eps, child.momentum, child.affine,
                                  child.track_running_stats)
            if child.affine:
                new.weight, new.bias = child.weight, child.bias
            if child.track_running_stats:
                new.running_mean, new.running_var = child.running_mean, child.running_var
                new.num_batches_tracked = child.num_batches_tracked
            new.train(child.training)
            setattr(module, name, new)
        else:
            sync_batchnorm(child)
    return module
