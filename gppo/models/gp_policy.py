"""The acting side of GPPO's model: a :class:`~gppo.models.gp_actor_critic.GPActorCritic` with
its factorisations cached while its parameters are unchanged."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from gppo.choices import ActionMode
from gppo.models.mixture import AUTHORS_SAMPLING

if TYPE_CHECKING:
    from gppo.models.gp_actor_critic import Factors, GPActorCritic


class GPPolicy(nn.Module):
    """The acting side of a :class:`GPActorCritic`, for :class:`gppo.agent.Agent`.

    Caches the factorisations while the parameters are unchanged, so evaluation steps cost a
    few small matrix products. Unchanged means: :meth:`invalidate` was not called and no
    parameter's version counter moved. The training loop must call :meth:`invalidate` after
    each update: parameters stored as views of one flat tensor (``gppo.models.flat``) are
    updated through that tensor, and their own version counters do not move.
    """

    def __init__(self, model: GPActorCritic) -> None:
        super().__init__()
        self.model = model
        self._generation = 0
        self._cache: tuple[tuple[int, int], Factors] | None = None

    def invalidate(self) -> None:
        """Forget the cached factorisations (the parameters have changed)."""
        self._generation += 1

    def factors(self) -> Factors:
        """Every layer's factorisation: the cached one, or made anew (without autograd) when the
        parameters have changed."""
        key = (self._generation, sum(p._version for p in self.model.parameters()))
        if self._cache is None or self._cache[0] != key:
            with torch.no_grad():
                self._cache = (key, self.model.factorise())
        return self._cache[1]

    @torch.no_grad()
    def act(self, obs: Tensor, mode: ActionMode, generator: torch.Generator | None) -> Tensor:
        """Canonical actions ``(n, A)``: the mixture mean, a sample as the model samples in
        training, or a sample by the authors' sampler (:data:`AUTHORS_SAMPLING`)."""
        if mode == "mean":
            return self.model.policy_mean(self.factors(), obs)
        sampling = AUTHORS_SAMPLING if mode == "authors" else self.model.sampling
        return self.model.sample_policy(self.factors(), obs, sampling, generator)
