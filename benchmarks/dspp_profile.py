"""Where the milliseconds of one GPPO training minibatch go, and the floor they imply.

One minibatch (forward + backward of the two mixture log-likelihoods and the KL, as
``dspp_versions.py`` times it), M=128, Q=8, the authors' ``separate`` architecture, one torch
thread, under ``torch.profiler`` with shapes recorded. Each operator's self time is put in one
row of a table, with its FLOP count (matrix products, from their shapes) or the bytes it moves
(elementwise passes: every input and output read or written once):

- ``large products``: batched products with both inner sizes >= 64, of the ``(N, M) x (M, M)``
  kind (the forward's ``k [L^-T | alpha]`` and the backward's two, at the first layer's
  ``N = n`` and the later layers' ``N = Q n``), and a first layer's kernel product when the
  observations are wide (Humanoid-v5's 348);
- ``thin products``: products with an inner size below 64 (the log-kernel ``x_aug z_aug`` and
  its two gradients);
- ``factorisation``: Cholesky, triangular solve, and the ``(M, M) x (M, M)`` products of
  ``K_zz -> [L^-T | L^-T m]``'s backward;
- ``kernel passes``: elementwise operators over tensors of at least ``N M`` elements;
- ``small operators``: everything else (means, sigma inputs, mixtures, the optimiser-free
  rest of autograd), mostly per-operator overhead.

The floor is the products' FLOPs at the single-thread float32 rate measured in the same run
on this machine (a ``(6, 4096, 128) x (6, 128, 129)`` product, the large products' own
shape). Passes are given in bytes and the rate they reached, beside the copy bandwidth the
run measures: much of a pass's data is still in cache, so bytes over that bandwidth is no
floor.

    python benchmarks/dspp_profile.py [--tasks walker2d humanoid humanoid256] [--reps 5]
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from collections.abc import Callable

import torch
from gppo_speed import timed  # the benchmarks folder is first on sys.path
from torch.profiler import ProfilerActivity, profile

from gppo.models.gp_actor_critic import GPActorCritic

M, Q = 128, 8
#: task -> (obs dim, action dim, minibatch): Walker2d-v5 and Humanoid-v5 at our minibatch of
#: 512, and Humanoid-v5 at the authors' 256.
TASKS = {
    "walker2d": (17, 6, 512),
    "humanoid": (348, 17, 512),
    "humanoid256": (348, 17, 256),
}
PRODUCTS = {"aten::bmm", "aten::mm", "aten::baddbmm", "aten::baddbmm_", "aten::addmm"}
FACTORISATION = {"aten::linalg_cholesky_ex", "aten::linalg_solve_triangular"}
#: Children that allocate or re-view memory: an operator with only these computes itself.
BOOKKEEPING = {
    "aten::empty", "aten::empty_strided", "aten::empty_like", "aten::as_strided", "aten::view",
    "aten::resize_", "aten::expand", "aten::unsqueeze", "aten::squeeze", "aten::transpose",
    "aten::t", "aten::reshape", "aten::_reshape_alias", "aten::alias", "aten::select",
    "aten::slice", "aten::detach", "aten::result_type", "aten::resolve_conj",
    "aten::resolve_neg", "aten::contiguous", "aten::lift_fresh",
}  # fmt: skip


def machine_rates(reps: int) -> tuple[float, float]:
    """``(float32 product FLOP/s, copy bytes/s)`` on one thread, median of ``reps``."""
    a, b = torch.rand(6, 4096, M), torch.rand(6, M, M + 1)
    flops = 2 * 6 * 4096 * M * (M + 1)
    rate = flops / timed(lambda: torch.bmm(a, b), reps)
    src, dst = torch.rand(6, 4096, M), torch.empty(6, 4096, M)
    bandwidth = 2 * 4 * src.numel() / timed(lambda: dst.copy_(src), reps)
    return rate, bandwidth


def minibatch_step(obs_dim: int, act_dim: int, batch: int) -> Callable[[], None]:
    torch.manual_seed(0)
    model = GPActorCritic(
        obs_dim, act_dim, "separate", (act_dim,), (act_dim,), M, Q, "mean_field", 1e-4
    )
    obs, actions = torch.randn(batch, obs_dim), torch.randn(batch, act_dim)
    targets = torch.randn(batch)

    def step() -> None:
        model.zero_grad()
        pol, val = model.both(model.factorise(), obs)
        loss = pol.log_prob(actions).mean() + val.log_prob(targets.unsqueeze(-1)).mean()
        (-(loss - 0.5 * model.kl_divergence() / 2288)).backward()

    return step


def product_flops(shapes: list[list[int]]) -> tuple[float, int]:
    """``(FLOPs, smallest inner size)`` of a (batched) product from its input shapes."""
    a, b = shapes[-2], shapes[-1]
    if len(shapes) == 3 and len(shapes[0]) == 0:  # addmm(bias, a, b)
        a, b = shapes[1], shapes[2]
    batch = a[0] if len(a) == 3 else 1
    rows, inner, cols = a[-2], a[-1], b[-1]
    return 2.0 * batch * rows * inner * cols, min(rows, inner, cols)


def classify(name: str, shapes: list[list[int]], big: int) -> tuple[str, float, float]:
    """``(row, FLOPs, bytes)`` of one operator call."""
    if name in PRODUCTS and len(shapes) >= 2 and all(len(s) >= 2 for s in shapes[-2:]):
        flops, smallest = product_flops(shapes)
        a = shapes[-2]
        if smallest < 64:
            return "thin products", flops, 0.0
        if a[-2] <= M and a[-1] <= M + 1:
            return "factorisation", flops, 0.0
        return "large products", flops, 0.0
    if name in FACTORISATION:
        return "factorisation", 0.0, 0.0
    sizes = [math.prod(s) for s in shapes if s]
    if sizes and max(sizes) >= big and name not in BOOKKEEPING:
        # Inputs read once, the output (the largest shape) written once.
        return "kernel passes", 0.0, 4.0 * (sum(sizes) + max(sizes))
    return "small operators", 0.0, 0.0


def profile_task(task: str, reps: int, rate: float, bandwidth: float) -> None:
    obs_dim, act_dim, batch = TASKS[task]
    step = minibatch_step(obs_dim, act_dim, batch)
    wall = timed(step, reps)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for _ in range(reps):
            step()
    rows: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0.0])
    big = Q * batch * M // 2  # a policy GP's (Q n, M) kernel, halved: no smaller tensor counts
    for event in prof.events():
        shapes = [list(s) for s in (event.input_shapes or [])]
        row, flops, nbytes = classify(event.name, shapes, big)
        if event.name.startswith(("autograd::", "KernelMarginals", "WhitenedFactor")):
            row = "small operators"  # the Function nodes' own Python, not their operators
        if any(child.name not in BOOKKEEPING for child in event.cpu_children):
            # An operator made of others (vecdot = mul + sum): its work is counted in them,
            # its self time (dispatch) here.
            nbytes = 0.0
        cell = rows[row]
        cell[0] += event.self_cpu_time_total / reps / 1e6
        cell[1] += flops / reps
        cell[2] += nbytes / reps
    total = sum(cell[0] for cell in rows.values())
    print(
        f"\n{task} (obs {obs_dim}, actions {act_dim}, minibatch {batch}): wall {wall * 1e3:.1f}"
        f" ms unprofiled; profiled self time {total * 1e3:.1f} ms (the profiler's own overhead"
        f" is in it: compare rows, not the two totals)"
    )
    head = ("ms", 8), ("share", 6), ("GFLOP", 7), ("GFLOP/s", 8), ("MB", 8), ("GB/s", 6)
    print(f"{'row':18s} " + " ".join(f"{name:>{width}s}" for name, width in head))
    order = ["large products", "thin products", "factorisation", "kernel passes", "small operators"]
    for row in order:
        seconds, flops, nbytes = rows.get(row, [0.0, 0.0, 0.0])
        speed = f"{flops / seconds / 1e9:8.1f}" if flops else f"{'-':>8s}"
        traffic = f"{nbytes / seconds / 1e9:6.1f}" if nbytes else f"{'-':>6s}"
        print(
            f"{row:18s} {seconds * 1e3:8.1f} {seconds / total:6.1%} {flops / 1e9:7.2f} {speed}"
            f" {nbytes / 1e6:8.1f} {traffic}"
        )
    large = rows.get("large products", [0.0, 0.0, 0.0])[1] / rate
    products = sum(rows.get(r, [0.0, 0.0, 0.0])[1] for r in order[:3]) / rate
    print(
        f"floor: the large products at {rate / 1e9:.1f} GFLOP/s {large * 1e3:.1f} ms, all products"
        f" {products * 1e3:.1f} ms; wall / all products' floor {wall / products:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    rate, bandwidth = machine_rates(10)
    print(
        f"one thread: float32 product {rate / 1e9:.1f} GFLOP/s ((6, 4096, 128) x (6, 128, 129)),"
        f" copy {bandwidth / 1e9:.1f} GB/s (read + write)"
    )
    for task in args.tasks:
        profile_task(task, args.reps, rate, bandwidth)


if __name__ == "__main__":
    main()
