"""SMILING (Wu et al., "Diffusing States and Matching Scores"): a reward from two score models, no classifier.

An expert score model ε_E, trained once on the expert states and then frozen, and a learner score model ε_π,
trained on the states the learner visits, both predict the noise of ``x_t = sqrt(ᾱ_t) s + sqrt(1 - ᾱ_t) ε``. The
reward of a state is how much worse the learner's model denoises it than the expert's
(:func:`smiling_reward`), averaged over a fixed grid of timesteps with the same ``(t, ε)`` for both models
(:class:`ScoreMatchingScorer`). :class:`ScoreMatchingTrainer` does the training side. docs/methods.md, "SMILING",
lists the authors' code line by line and where this version differs.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> scorer = ScoreMatchingScorer(3, hidden=16, num_timesteps=50, grid=5)
    >>> module = TensorDictModule(scorer, in_keys=["observation"], out_keys=["disc_logit"])
    >>> module(TensorDict(observation=torch.randn(4, 3), batch_size=[4]))["disc_logit"].shape
    torch.Size([4, 1])
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from edail_trl.diffusion import denoising_loss, linear_alpha_bar, q_sample
from edail_trl.exploration import ExploratorySplit, load_buffer_state
from edail_trl.nets import UnconditionalDenoiser

__all__ = ["ScoreMatchingScorer", "ScoreMatchingTrainer", "grid_timesteps", "smiling_reward"]


def smiling_reward(learner_error: torch.Tensor, expert_error: torch.Tensor) -> torch.Tensor:
    """SMILING's reward of a state: the learner model's denoising error minus the expert model's,
    ``‖ε_π(x_t, t) − ε‖² / d − ‖ε_E(x_t, t) − ε‖² / d``, both on the same ``x_t`` and ``ε``; positive where
    the expert's model explains the state better (``algorithm/diffusion.py`` L325–331 of the authors' code).

    >>> smiling_reward(torch.tensor([0.9, 0.2]), torch.tensor([0.3, 0.5]))
    tensor([ 0.6000, -0.3000])
    """
    return learner_error - expert_error


def grid_timesteps(num_timesteps: int, count: int) -> torch.Tensor:
    """The reward's timesteps ``0, T/K, 2T/K, ...`` (``arange(0, T, T // K)``, as the authors' code).

    >>> grid_timesteps(5000, 5).tolist()
    [0, 1000, 2000, 3000, 4000]
    """
    if count < 1 or num_timesteps % count:
        raise ValueError(f"the grid's count must divide num_timesteps ({num_timesteps}), got {count}.")
    return torch.arange(0, num_timesteps, num_timesteps // count)


class ScoreMatchingScorer(nn.Module):
    """The two score models and the reward ``r(s)`` of :func:`smiling_reward`, mean over the timestep grid.

    States are standardised by fixed statistics (:meth:`fit_standardisation`, from the expert states when the
    expert model is trained) before both models see them. The learner model's recent states (a FIFO of
    ``capacity``) live here too, so a checkpoint of this module is the whole SMILING state.

    Args:
        data_dim: size of a state (or of [s, a]).

    Keyword Args:
        hidden, depth, time_dim: each ε-predictor's width, hidden layers and time embedding (the authors': 256, 1,
            16, LeakyReLU).
        num_timesteps: T of the linear β schedule (1e-4 to 0.02; the authors': 5000).
        grid: K timesteps of the reward's grid (the authors': 500).
        capacity: states the learner model is trained from (the authors': 200,000).
        pass_rows: (state, timestep) rows per forward pass, at most (one state's whole grid at the least):
            small enough that a pass's activations stay in the CPU's cache. 2,048 rows of the 256-wide models
            (2 MB of activations) compute the Maze2D reward of 4,096 states 3.4x faster than passes of 102,400
            rows (benchmarks/score_matching.py). It bounds memory and time, not the distribution of the result.
    """

    def __init__(self, data_dim: int, *, hidden: int = 256, depth: int = 1, time_dim: int = 16,
                 num_timesteps: int = 5000, grid: int = 500, capacity: int = 200_000,
                 pass_rows: int = 2048) -> None:
        super().__init__()
        if pass_rows < 1:
            raise ValueError(f"pass_rows must be >= 1, got {pass_rows}.")
        make = lambda: UnconditionalDenoiser(data_dim, hidden=hidden, depth=depth, time_dim=time_dim,  # noqa: E731
                                             activation=nn.LeakyReLU)
        self.expert, self.learner = make(), make()
        self.register_buffer("alpha_bar", linear_alpha_bar(num_timesteps))
        self.register_buffer("grid", grid_timesteps(num_timesteps, grid))
        self.register_buffer("loc", torch.zeros(data_dim))
        self.register_buffer("scale", torch.ones(data_dim))
        self.register_buffer("expert_trained", torch.tensor(False))
        self.pass_rows = pass_rows
        self.memory = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device="auto"))  # the states' device

    def fit_standardisation(self, states: torch.Tensor, eps: float = 1e-6) -> None:
        """Fix the standardisation to ``states``' mean and std (per feature, floored at ``eps``)."""
        self.loc.copy_(states.mean(0))
        self.scale.copy_(states.std(0).clamp_min(eps) if states.shape[0] > 1 else torch.ones_like(self.scale))

    def standardise(self, states: torch.Tensor) -> torch.Tensor:
        return (states - self.loc) / self.scale

    def errors(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(learner, expert)`` denoising errors ``[B, 1]`` of standardised states ``x0`` ``[B, d]``, each the
        mean over every grid timestep with one fresh ``ε`` per (state, t) shared by the two models. States go
        through in blocks, each block's grid in chunks, so that no pass has more than ``pass_rows`` rows."""
        block = min(x0.shape[0], self.pass_rows)
        chunk = max(1, self.pass_rows // block)
        parts = [self._block_errors(states, chunk) for states in x0.split(block)]
        return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])

    def _block_errors(self, x0: torch.Tensor, chunk: int) -> tuple[torch.Tensor, torch.Tensor]:
        learner, expert = torch.zeros(x0.shape[0], 1, device=x0.device), torch.zeros(x0.shape[0], 1, device=x0.device)
        for ts in self.grid.split(chunk):
            t = ts.repeat_interleave(x0.shape[0])  # chunk-major, like x below: every state meets every t
            x = x0.repeat(ts.numel(), 1)
            noise = torch.randn_like(x)
            x_t = q_sample(x, t, noise, self.alpha_bar)
            for net, total in ((self.learner, learner), (self.expert, expert)):
                err = (net(x_t, t) - noise).square().mean(-1).reshape(ts.numel(), x0.shape[0], 1)
                total += err.sum(0)
        return learner / self.grid.numel(), expert / self.grid.numel()

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The reward ``[B, 1]`` of raw states (the inputs are concatenated: a state, or a state and action)."""
        x0 = self.standardise(torch.cat(inputs, dim=-1).flatten(0, -2))
        learner, expert = self.errors(x0)
        return smiling_reward(learner, expert).reshape(*inputs[0].shape[:-1], 1)

    def remember(self, states: torch.Tensor) -> None:
        """Add visited raw states to the learner model's FIFO."""
        self.memory.extend(TensorDict(state=states.detach().flatten(0, -2), batch_size=[states[..., 0].numel()]))

    def get_extra_state(self) -> dict:
        return {"memory": self.memory.state_dict()}

    def set_extra_state(self, state: dict) -> None:
        load_buffer_state(self.memory, state["memory"])


class ScoreMatchingTrainer:
    """SMILING's training side, with :class:`~edail_trl.trainer.DiscriminatorTrainer`'s interface
    (``update(expert, agent) -> metrics``, ``optimizer``, ``split``), so that the imitation loop runs it unchanged.

    The first :meth:`update` fixes the standardisation to the expert states and trains the expert model on them
    for ``expert_steps`` (then it is frozen); every update stores the agent's states in the FIFO and trains the
    learner model ``learner_steps`` steps on batches drawn from it with replacement. Both use the plain
    noise-prediction loss at uniform ``t`` and AdamW (the authors': lr 5e-3, batch 1024, about 20k expert steps,
    98 learner steps per 1,001 environment steps).

    Args:
        module: a ``TensorDictModule`` around a :class:`ScoreMatchingScorer`; its ``in_keys`` are the entries of
            ``expert`` and ``agent`` it reads.
        split: the run's exploratory split (SMILING has none; an empty one keeps the run's checkpoint layout).
    """

    def __init__(self, module: TensorDictModule, split: ExploratorySplit, *, lr: float = 5e-3,
                 batch_size: int = 1024, expert_steps: int = 20_000, learner_steps: int = 98) -> None:
        for name, value in (("batch_size", batch_size), ("expert_steps", expert_steps),
                            ("learner_steps", learner_steps)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}.")
        self.module, self.split = module, split
        self.scorer: ScoreMatchingScorer = module.module
        self.optimizer = torch.optim.AdamW(self.scorer.learner.parameters(), lr=lr)
        self.lr, self.batch_size = lr, batch_size
        self.expert_steps, self.learner_steps = expert_steps, learner_steps

    @property
    def discriminator(self) -> nn.Module:
        return self.module

    def _states(self, pairs: TensorDictBase) -> torch.Tensor:
        return torch.cat([pairs[k] for k in self.module.in_keys], dim=-1).flatten(0, -2)

    def _step(self, net: nn.Module, optimizer: torch.optim.Optimizer, x0: torch.Tensor) -> float:
        loss = denoising_loss(net, self.scorer.standardise(x0), None, self.scorer.alpha_bar).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return loss.item()

    def update(self, expert: TensorDictBase, agent: TensorDictBase) -> dict[str, float]:
        scorer, metrics = self.scorer, {}
        if not bool(scorer.expert_trained):
            states = self._states(expert)
            scorer.fit_standardisation(states)
            optimizer = torch.optim.AdamW(scorer.expert.parameters(), lr=self.lr)
            for _ in range(self.expert_steps):
                loss = self._step(scorer.expert, optimizer, states[torch.randint(states.shape[0], (self.batch_size,))])
            scorer.expert_trained.fill_(True)
            scorer.expert.requires_grad_(False)
            metrics["expert_score_loss"] = loss
        scorer.remember(self._states(agent))
        losses = [self._step(scorer.learner, self.optimizer, scorer.memory.sample(self.batch_size)["state"])
                  for _ in range(self.learner_steps)]
        metrics.update(learner_score_loss=sum(losses) / len(losses), score_memory=float(len(scorer.memory)))
        return metrics
