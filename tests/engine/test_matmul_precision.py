"""The bfloat16 gradient products against float64, on inputs that stress them.

Stated tolerances (``gppo.models.matmul_precision``):

- forwards are untouched by the choice: component means and variances, and so the loss, are
  bit-identical between the float32 and bfloat16 paths;
- bfloat16 adds at most 2e-2 of the float64 gradient's norm to the float32 path's own error, for
  every parameter (measured: at most 9e-3, typically 1e-3). The float32 path's own error is up to
  3e-2 at Humanoid-v5 sizes for a few parameters (17-d log-densities summed in float32), and is
  only checked for sanity here: ``tests/engine/test_dspp.py`` holds the maths against GPyTorch in
  float64;
- the bfloat16 path really is a different computation where the CPU has the units (its gradients
  differ from float32's), so the test cannot pass by quietly running float32.

Stress: points on top of inducing points, where a layer's variance is a difference of nearly
equal terms; posterior standard deviations down to 0.02; the former default jitter 1e-2 and
the present 1e-4; Walker2d-v5 (17-d observations, 6 actions) and Humanoid-v5 (348-d, 17
actions) sizes.
"""

from __future__ import annotations

import pytest
import torch

from gppo.models.gp_actor_critic import GPActorCritic
from gppo.models.matmul_precision import has_bf16_matrix_units, resolve

SIZES = {"walker2d": (17, 6), "humanoid": (348, 17)}
M, Q = 128, 8


def _model(
    obs_dim: int, act_dim: int, jitter: float, raw_lengthscale: float | None = None
) -> GPActorCritic:
    torch.manual_seed(0)
    model = GPActorCritic(
        obs_dim, act_dim, "separate", (act_dim,), (act_dim,), M, Q, "mean_field", jitter
    )
    with torch.no_grad():  # a trained-looking posterior: confident in places, shifted means
        for name, p in model.named_parameters():
            if name.endswith("variational_stddev"):
                p.uniform_(0.02, 1.0)
            elif name.endswith("variational_mean"):
                p.normal_()
            elif name.endswith("raw_lengthscale") and raw_lengthscale is not None:
                # Long lengthscales couple the inducing points: K_zz as ill-conditioned as
                # the jitter lets it be.
                p.fill_(raw_lengthscale)
    return model


def _inputs(model: GPActorCritic, obs_dim: int, n: int) -> torch.Tensor:
    """Half the batch on (copies of) first-layer inducing points, half random."""
    g = torch.Generator().manual_seed(1)
    z = model.policy_net.layer(0).inducing_points.detach()[0]  # (M, obs_dim)
    near = z[torch.arange(n // 2) % M] + 1e-3 * torch.randn(n // 2, obs_dim, generator=g)
    return torch.cat([near, torch.randn(n - n // 2, obs_dim, generator=g)])


def _loss_and_grads(
    model: GPActorCritic, obs: torch.Tensor, actions: torch.Tensor, targets: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    model.zero_grad()
    pol, val = model.both(model.factorise(), obs)
    loss = -(
        pol.log_prob(actions).mean()
        + val.log_prob(targets.unsqueeze(-1)).mean()
        - 0.5 * model.kl_divergence() / 2048
    )
    loss.backward()
    grads = {
        name: p.grad.detach().clone() for name, p in model.named_parameters() if p.grad is not None
    }
    return loss.detach(), pol.var.detach(), pol.mean.detach(), grads


@pytest.mark.parametrize(
    ("size", "raw_lengthscale"), [("walker2d", None), ("humanoid", None), ("walker2d", 5.0)]
)
@pytest.mark.parametrize("jitter", [1e-2, 1e-4])
def test_the_float32_path_holds_against_float64_on_stress_inputs(
    size: str, raw_lengthscale: float | None, jitter: float
) -> None:
    """On every CPU (the bfloat16 test below needs matrix units): the float32 forward and
    gradients of the whole loss, inputs on inducing points included, against float64; also
    with lengthscales of ~5, where K_zz is as ill-conditioned as the jitter allows."""
    obs_dim, act_dim = SIZES[size]
    n = 96 if size == "humanoid" else 192
    model = _model(obs_dim, act_dim, jitter, raw_lengthscale)
    obs = _inputs(model, obs_dim, n)
    g = torch.Generator().manual_seed(2)
    actions, targets = torch.randn(n, act_dim, generator=g), torch.randn(n, generator=g)
    reference = _model(obs_dim, act_dim, jitter, raw_lengthscale).to(torch.float64)
    ref_loss, ref_var, ref_mean, ref_grads = _loss_and_grads(
        reference, obs.double(), actions.double(), targets.double()
    )
    model.set_gradient_products("float32")
    loss32, var32, mean32, grads32 = _loss_and_grads(model, obs, actions, targets)
    # Measured: variances within 2.3e-5 of float64 (relative), long lengthscales included; the
    # quadratic form k^T (L^-T (S - I) L^-1) k of the variance was off by 1.4e-2 there.
    torch.testing.assert_close(var32.double(), ref_var, rtol=2e-4, atol=0.0)
    # Means: within 1e-4 (absolute); 5e-4 at long lengthscales and jitter 1e-4, where
    # alpha = L^-T m itself carries K_zz's conditioning (the code before measured the same).
    mean_atol = 1e-4 if raw_lengthscale is None else 1e-3
    torch.testing.assert_close(mean32.double(), ref_mean, rtol=0.0, atol=mean_atol)
    torch.testing.assert_close(loss32.double(), ref_loss, rtol=1e-5, atol=0.0)
    assert grads32.keys() == ref_grads.keys()
    # Measured: at most 8e-4 (Walker2d-v5; long lengthscales 7e-4) and 3e-2 (Humanoid-v5: the
    # first layer's 348 lengthscales, and the mixture weights); a kernel layout that computed
    # the lengthscales' gradient as a difference of large sums measured 3e-3 and 0.15, the
    # quadratic-form variance 1.1e-2 at long lengthscales.
    tolerance = {"walker2d": 2e-3, "humanoid": 6e-2}[size]
    for name, ref in ref_grads.items():
        scale = ref.norm().item()
        if scale > 0.0:
            err = (grads32[name].double() - ref).norm().item() / scale
            assert err < tolerance, f"{name}: float32 gradient off by {err:.1e} of its norm"


@pytest.mark.parametrize("size", sorted(SIZES))
@pytest.mark.parametrize("jitter", [1e-2, 1e-4])
def test_bf16_gradient_products_keep_forwards_exact_and_gradients_close(
    size: str, jitter: float
) -> None:
    if not has_bf16_matrix_units():
        pytest.skip("this CPU has no bfloat16 matrix units: the bfloat16 path is never chosen")
    obs_dim, act_dim = SIZES[size]
    n = 96 if size == "humanoid" else 192
    model = _model(obs_dim, act_dim, jitter)
    obs = _inputs(model, obs_dim, n)
    g = torch.Generator().manual_seed(2)
    actions, targets = torch.randn(n, act_dim, generator=g), torch.randn(n, generator=g)

    reference = _model(obs_dim, act_dim, jitter).to(torch.float64)
    _, ref_var, ref_mean, ref_grads = _loss_and_grads(
        reference, obs.double(), actions.double(), targets.double()
    )
    model.set_gradient_products("float32")
    loss32, var32, mean32, grads32 = _loss_and_grads(model, obs, actions, targets)
    model.set_gradient_products("bfloat16")
    loss16, var16, mean16, grads16 = _loss_and_grads(model, obs, actions, targets)

    assert torch.equal(loss16, loss32)
    assert torch.equal(var16, var32)
    assert torch.equal(mean16, mean32)
    # The float32 forward itself is accurate even where the variance cancels.
    torch.testing.assert_close(var32.double(), ref_var, rtol=2e-3, atol=0.0)
    torch.testing.assert_close(mean32.double(), ref_mean, rtol=0.0, atol=1e-4)
    assert grads16.keys() == grads32.keys() == ref_grads.keys()
    differs = False
    for name, ref in ref_grads.items():
        scale = ref.norm().item()
        if scale == 0.0:
            continue
        err32 = (grads32[name].double() - ref).norm().item() / scale
        err16 = (grads16[name].double() - ref).norm().item() / scale
        assert err32 < 0.1, f"{name}: float32 gradient off by {err32:.1e} of its norm"
        assert err16 < err32 + 2e-2, (
            f"{name}: bfloat16 adds {err16 - err32:.1e} of the gradient's norm to float32's error"
        )
        differs |= not torch.equal(grads16[name], grads32[name])
    if not differs:
        # Seen on an AMD EPYC (Zen 4, AVX-512 BF16, no AMX): oneDNN there leaves products of
        # Humanoid's size (768 x 128 x 128) to float32 even at "medium" precision, while it
        # rounds Walker2d's (1536 x 128 x 128). Nothing ran in bfloat16 to check.
        pytest.skip("this CPU's oneDNN computed these products in float32 at medium precision")


def test_auto_takes_bf16_only_where_the_cpu_has_the_units() -> None:
    assert resolve("auto", bf16_units=True) == "bfloat16"
    assert resolve("auto", bf16_units=False) == "float32"
    assert resolve("float32", bf16_units=True) == "float32"
    assert resolve("bfloat16", bf16_units=False) == "bfloat16"
    assert resolve("auto") == ("bfloat16" if has_bf16_matrix_units() else "float32")


def test_the_choice_reaches_every_layer_and_the_run_record() -> None:
    from gppo.algorithms import Budget, train
    from gppo.envs import EnvSpec

    model = _model(4, 1, 1e-2)
    model.set_gradient_products("bfloat16")
    layers = [m for m in model.modules() if hasattr(m, "gradient_products")]
    assert len(layers) > 4
    assert all(m.gradient_products == "bfloat16" for m in layers)
    env = EnvSpec("InvertedPendulum-v5", num_envs=2)
    overrides = {"rollout_steps": 16, "minibatch_size": 16, "epochs": 1, "num_inducing": 8}
    for choice in ("float32", "bfloat16"):
        _, result = train("gppo", env, 0, Budget(32), overrides | {"gradient_products": choice})
        assert result.numerics == {"gradient_products": choice}
    _, result = train("gppo", env, 0, Budget(32), overrides)
    assert result.numerics == {"gradient_products": "float32"}  # the default


def test_ddpg_update_products_in_bf16_stay_close_to_float64() -> None:
    """DDPG's critic at its training sizes (256x256, batch 256): loss and weight gradients.

    Measured: the loss within 1e-3, the weight gradients 5e-3 to 8e-2 of their norms from
    float64 (float32: 3e-7). Much coarser than GPPO's gradient products, which is why DDPG's
    default stays float32 (``DDPGConfig.update_matmuls``).
    """
    if not has_bf16_matrix_units():
        pytest.skip("this CPU has no bfloat16 matrix units: the bfloat16 path is never chosen")
    from gppo.models.backprop import mlp_backward, mlp_forward
    from gppo.models.matmul_precision import products_in
    from gppo.models.mlp import QNet

    torch.manual_seed(0)
    critic = QNet(17, 6, (256, 256), "relu")
    x, target = torch.randn(256, 23), torch.randn(256)

    def loss_and_grads(
        net: torch.nn.Module, inputs: torch.Tensor, y: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        for p in net.parameters():
            p.grad = torch.zeros_like(p)
        with torch.no_grad():
            q, saved = mlp_forward(net, inputs)
            err = q.squeeze(-1) - y
            mlp_backward(net, saved, err.mul(2.0 / len(y)).unsqueeze(-1))
        return err.square().mean(), [p.grad.clone() for p in net.parameters()]

    ref_loss, ref_grads = loss_and_grads(_as_float64(critic.net), x.double(), target.double())
    with products_in("bfloat16"):
        loss16, grads16 = loss_and_grads(critic.net, x, target)
    loss32, grads32 = loss_and_grads(critic.net, x, target)
    if torch.equal(loss16, loss32) and all(map(torch.equal, grads16, grads32)):
        # As for GPPO's smaller products: on an AMD EPYC (Zen 4, AVX-512 BF16, no AMX)
        # oneDNN leaves these to float32 at "medium" precision; nothing ran in bfloat16.
        pytest.skip("this CPU's oneDNN computed these products in float32 at medium precision")
    assert abs(loss16.item() - ref_loss.item()) < 1e-2 * ref_loss.item()
    for g16, g32, ref in zip(grads16, grads32, ref_grads, strict=True):
        assert (g32.double() - ref).norm() < 1e-4 * ref.norm()
        assert (g16.double() - ref).norm() < 0.1 * ref.norm()


def _as_float64(net: torch.nn.Module) -> torch.nn.Module:
    import copy

    return copy.deepcopy(net).to(torch.float64)


def test_ddpg_records_its_update_arithmetic() -> None:
    from gppo.algorithms import Budget, train
    from gppo.envs import EnvSpec

    env = EnvSpec("Pendulum-v1", num_envs=1)
    tiny = {"hidden": (16, 16), "start_steps": 20, "update_after": 20, "update_every": 10}
    for choice in ("float32", "bfloat16"):
        _, result = train("ddpg", env, 0, Budget(60), tiny | {"update_matmuls": choice})
        assert result.numerics == {"update_matmuls": choice}
    _, result = train("ddpg", env, 0, Budget(60), tiny)
    assert result.numerics == {"update_matmuls": "float32"}  # the default
