"""Adam over the Gaussian map with per-parameter learning rates and row-wise state surgery.

Densify, prune and seeding change the number of Gaussians. Rebuilding Adam each time would throw
away the moment estimates of every surviving Gaussian; instead `remap` carries each new row's state
over from a source row (or starts it at zero), which is what 3DGS implementations do by hand for
each operation. One primitive covers them all: prune = keep some rows, seed = append rows with no
source, clone/split = append rows with fresh state.
"""
from __future__ import annotations

import torch

from mapping.gaussians import PARAM_NAMES, GaussianModel


class MapOptimizer:
    def __init__(self, model: GaussianModel, lrs: dict[str, float]):
        missing = set(PARAM_NAMES) - set(lrs)
        if missing:
            raise ValueError(f"MapOptimizer: no learning rate for {sorted(missing)}")
        self.model = model
        groups = [{"params": [model.params[name]], "lr": lrs[name], "name": name}
                  for name in PARAM_NAMES]
        self.adam = torch.optim.Adam(groups, eps=1e-15)

    def add_exposure(self, param: torch.Tensor, lr: float) -> None:
        self.adam.add_param_group({"params": [param], "lr": lr, "name": "exposure"})

    def zero_grad(self) -> None:
        self.adam.zero_grad(set_to_none=True)

    def step(self) -> None:
        self.adam.step()

    def _group(self, name: str) -> dict:
        return next(g for g in self.adam.param_groups if g["name"] == name)

    def remap(self, new_params: dict[str, torch.Tensor], anchor: torch.Tensor,
              source: torch.Tensor) -> None:
        """Install `new_params` (M rows) in the model; row i inherits Adam state from old row
        `source[i]`, or starts fresh where `source[i] < 0`."""
        source = source.to(torch.int64)
        inherit = source >= 0
        safe = source.clamp_min(0)
        old = dict(self.model.params)
        self.model.replace(new_params, anchor)
        for name in PARAM_NAMES:
            group = self._group(name)
            new = self.model.params[name]
            group["params"] = [new]
            state = self.adam.state.pop(old[name], None)
            if not state:
                continue
            shape = (-1,) + (1,) * (new.dim() - 1)
            mask = inherit.view(shape)
            for key in ("exp_avg", "exp_avg_sq"):
                rows = state[key][safe] if len(old[name]) else torch.zeros_like(new)
                state[key] = torch.where(mask, rows, torch.zeros_like(rows))
            self.adam.state[new] = state

    def reset_state(self, name: str) -> None:
        """Forget Adam moments of one parameter (after it was overwritten, e.g. opacity reset)."""
        param = self.model.params[name]
        self.adam.state.pop(param, None)
