"""``shapespace train-generator`` under torchrun (2 processes, gloo on the CPU) against one
process: the same model up to rounding, one writer, resumable under any number of processes.

About the tolerances. A few weights have a gradient that is zero up to rounding (e.g. the
``l1.bias`` channels that StyleSphere's point normalization cancels, the discriminator's conv
biases before a BatchNorm): ~1e-9 of either sign, which Adam turns into steps of up to ~lr/2.
Those weights random-walk differently in *any* two runs that round differently (another
thread count too), and nothing the model computes depends on them. So trained VAEs are
compared on what they compute (decoded shapes, encoder latents, the loss log) and on the
weights elementwise for all but a few per mille of them. The GAN amplifies rounding much more
(two single-process runs with 1 and 2 threads differ by 0.3 in their samples after 6 steps),
so its discriminator's BatchNorm and the generator behind it are checked on one step's
gradients, which must be the full-batch gradients. A real bug (ranks training on their own
shares, gradients not summed, per-rank batch statistics, other random draws) moves outputs and
gradients by 1e-3 or more.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from shapespace.generators import distributed, load_generator
from shapespace.generators.train import TrainConfig, Trainer, config_from_json, train_generator

TINY = {"generator": {"n_points": 128, "latent_dim": 8, "width": 32, "style_dim": 16, "global_dim": 32},
        "steps": 6, "batch_size": 4, "points": 128, "template_points": 64, "pool_points": 256, "n_shapes": 4,
        "lr": 3e-3, "lr_g": 1e-3, "lr_d": 1e-3, "checkpoint_every": 3}
# one step of each objective, and SP-GAN's generator (BatchNorm2d and 1d) in the VAE; an odd
# batch of 5 for the GAN, split 2 + 3
STEP_CONFIGS = {
    "vae": {},
    "gan": {"objective": "gan", "batch_size": 5},
    "spgan": {"architecture": "spgan", "generator": {"n_points": 128, "latent_dim": 8, "k": 4, "style_dim": 16,
                                                      "global_dim": 32}},
}
ATOL = 1e-5


def _config(tmp_path, **kw) -> tuple[str, TrainConfig]:
    d = {**TINY, **kw}
    p = tmp_path / f"config-{len(list(tmp_path.glob('config-*')))}.json"
    p.write_text(json.dumps(d))
    return str(p), config_from_json(json.dumps(d))


def _torchrun(*args, check=True):
    """``python -m torch.distributed.run --standalone --nproc_per_node 2 ARGS`` (= torchrun)."""
    env = {k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK")}
    env["OMP_NUM_THREADS"] = "1"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *map(str, args)]
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    print(f"torchrun {' '.join(map(str, args[-3:]))}: {time.time() - t0:.1f} s")
    if check:
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    return r


def _train(out, config, *args, check=True):
    return _torchrun("-m", "shapespace", "train-generator", "chair", "--out", out, "--config", config, *args,
                     check=check)


def _state(path) -> dict:
    st = torch.load(path, map_location="cpu", weights_only=True)
    assert st["format"] == "shapespace-train-state"
    return st


def _weights_agree(a: dict, b: dict, atol=ATOL, share=0.995) -> None:
    """Elementwise within atol for all but (1 - share) of the floating-point weights (see the
    module docstring); integer buffers equal."""
    assert a.keys() == b.keys()
    close = total = 0
    worst = 0.0
    for k in a:
        if a[k].is_floating_point():
            close += int(torch.isclose(a[k], b[k], rtol=0, atol=atol).sum())
            total += a[k].numel()
            worst = max(worst, (a[k] - b[k]).abs().max().item())
        else:
            assert torch.equal(a[k], b[k]), k
    print(f"weights: {total - close} of {total} differ by more than {atol} (max {worst:.1e})")
    assert close >= share * total, f"{total - close} of {total} weights differ by more than {atol}"


def _same_outputs(g1, g2, pool=None) -> None:
    """Decoded shapes of fixed latents and, with ``pool``, the encoders' latents agree."""
    z = torch.randn(6, g1.latent_dim, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        d = (g1(z) - g2(z)).abs().max().item()
        e = 0.0 if pool is None else (g1.encoder(pool)[0] - g2.encoder(pool)[0]).abs().max().item()
    print(f"max |G1(z) - G2(z)| = {d:.1e}, max |E1(x) - E2(x)| = {e:.1e}")
    assert d < ATOL and e < ATOL


@pytest.fixture(scope="module")
def ddp3(tmp_path_factory):
    """A 2-process VAE run of 3 steps (its learning rate decayed over 3 steps): the folder of
    its config, the config, and torchrun's output."""
    d = tmp_path_factory.mktemp("ddp3")
    config, cfg = _config(d)
    r = _train(d / "run" / "g.pt", config, "--steps", "3")
    return d, config, replace(cfg, steps=3), r


def test_two_processes_train_the_single_process_vae(ddp3, tmp_path):
    d, _, cfg, r = ddp3
    one = tmp_path / "one" / "g.pt"
    train_generator("chair", one, cfg, progress=False)  # the same code, one process
    two = d / "run" / "g.pt"
    assert r.stdout.count("wrote generator") == 1  # printed by process 0 only
    # one writer: the same three files as one process, no temporary file left by a second one
    assert sorted(p.name for p in two.parent.iterdir()) == ["g.pt", "g.pt.data.npz", "g.pt.train.pt"]
    s1, s2 = _state(one.with_name("g.pt.train.pt")), _state(two.with_name("g.pt.train.pt"))
    assert s2["step"] == 3 and s2["history"].shape == (3, 4)
    # the full-batch losses of every step (each process computes only its share's part)
    assert torch.allclose(s1["history"], s2["history"], rtol=1e-5, atol=1e-7), (s1["history"], s2["history"])
    _weights_agree(s1["G"], s2["G"])
    _weights_agree(s1["E"], s2["E"])
    g1, g2 = load_generator(one), load_generator(two)
    _same_outputs(g1, g2, torch.from_numpy(np.load(two.with_name("g.pt.data.npz"))["pool"][:, :128]))
    assert torch.allclose(g1.latent_loc, g2.latent_loc, atol=ATOL)  # the prior fitted after training


def test_a_two_process_run_resumes(ddp3, tmp_path):
    d, config, _, _ = ddp3
    shutil.copytree(d / "run", tmp_path / "run")
    out = tmp_path / "run" / "g.pt"
    state = out.with_name("g.pt.train.pt")
    s3 = _state(state)
    assert s3["step"] == 3
    shutil.copy(state, tmp_path / "step3.pt")
    # a state exists: refused on every process, which all stop (none waits for the others)
    r = _train(out, config, check=False)
    assert r.returncode != 0 and "pass --resume" in r.stderr
    _train(out, config, "--resume")  # steps 4..6 of 6
    s6 = _state(state)
    assert s6["step"] == 6 and torch.equal(s6["history"][:3], s3["history"])  # continued from step 3
    # the same state resumed by one process
    _, cfg = _config(tmp_path)
    pool = np.load(out.with_name("g.pt.data.npz"))["pool"]
    one = Trainer(cfg, pool, ["s"] * len(pool), tmp_path / "one" / "g.pt", {})
    one.state_path.parent.mkdir()
    shutil.copy(tmp_path / "step3.pt", one.state_path)
    assert one.load_state() and one.step == 3
    one.run(progress=False)
    assert torch.allclose(torch.tensor(one.history, dtype=torch.float64), s6["history"], rtol=1e-5, atol=1e-7)
    s1 = _state(one.state_path)
    _weights_agree(s1["G"], s6["G"])
    _weights_agree(s1["E"], s6["E"])
    _same_outputs(load_generator(one.out), load_generator(out), torch.from_numpy(pool[:, :128]))


def _one_step(name: str) -> dict:
    """One training step of ``STEP_CONFIGS[name]`` on toy data, in this process's share of the
    batch: the gradients each optimizer steps with, the logged losses, the weights after."""
    d = {**TINY, **STEP_CONFIGS[name]}
    cfg = config_from_json(json.dumps(d))
    rng = np.random.default_rng(0)
    pool = (rng.uniform(-1, 1, (6, 256, 3)) * rng.uniform(0.2, 0.5, (6, 1, 3))).astype(np.float32)
    tr = Trainer(cfg, pool, ["s"] * 6, Path("unused.pt"), {})
    grads: dict[str, torch.Tensor] = {}
    for label, opt in (("opt", tr.opt), ("opt_d", tr.opt_d)):
        if opt is None:
            continue

        def record(*a, _opt=opt, _step=opt.step, _label=label, **k):
            for i, p in enumerate(p for g in _opt.param_groups for p in g["params"]):
                if p.grad is not None:
                    grads[f"{_label}.{i}"] = p.grad.clone()
            return _step(*a, **k)

        opt.step = record
    values = tr.train_step()
    weights = {f"{m}.{k}": v.clone() for m in ("G", "E", "D") if getattr(tr, m) is not None
               for k, v in getattr(tr, m).state_dict().items()}
    return {"grads": grads, "values": torch.tensor(values, dtype=torch.float64), "weights": weights}


def _main(out: str) -> None:
    """Under torchrun: every process writes its ``_one_step`` results to OUT/NAME.RANK.pt."""
    _, created = distributed.init("cpu")
    try:
        for name in STEP_CONFIGS:
            torch.save(_one_step(name), Path(out) / f"{name}.{distributed.rank()}.pt")
    finally:
        distributed.cleanup(created)


def test_a_step_on_two_processes_is_the_full_batch_step(tmp_path):
    _torchrun(__file__, tmp_path)
    for name in STEP_CONFIGS:
        ref = _one_step(name)  # one process, the whole batch
        r0, r1 = (torch.load(tmp_path / f"{name}.{r}.pt", weights_only=True) for r in (0, 1))
        for k, w in r0["weights"].items():  # in step: the same summed gradients, the same Adam
            assert torch.equal(w, r1["weights"][k]), (name, k)
        for k, w in ref["weights"].items():  # BatchNorm's running statistics: of the whole batch
            # (not the GAN's: its generator step runs D after D's update, which moved D's
            # BatchNorm-cancelled conv biases by rounding noise, and those shift the running means)
            if "running_" in k and name != "gan":
                assert torch.allclose(r0["weights"][k], w, rtol=1e-4, atol=1e-6), (name, k)
        assert torch.equal(r0["values"], r1["values"])
        assert torch.allclose(r0["values"], ref["values"], rtol=1e-5, atol=1e-8), (name, r0["values"], ref["values"])
        assert r0["grads"].keys() == ref["grads"].keys(), name
        # relative to the largest gradient of the same optimizer: the BatchNorm-cancelled
        # biases' gradients are rounding noise, relative to themselves as different as can be
        scale = {lab: max(g.abs().max().item() for k, g in ref["grads"].items() if k.startswith(lab + "."))
                 for lab in ("opt", "opt_d") if any(k.startswith(lab + ".") for k in ref["grads"])}
        worst = 0.0
        for k, g in ref["grads"].items():
            err = (r0["grads"][k] - g).abs().max().item() / scale[k.split(".")[0]]
            worst = max(worst, err)
            # 1e-4: the GAN's generator step runs through D after D's Adam step, where a few
            # near-zero gradients flipped sign by rounding (1e-7 elsewhere; bugs give >= 1e-2)
            assert err < 1e-4, (name, k, err)
        print(f"{name}: gradients within {worst:.1e} of the largest")


if __name__ == "__main__":
    _main(sys.argv[1])
