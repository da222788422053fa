"""Parity of the PPO side of the training loop with the reference code (``lipengcheng-nudt/EDAIL`` dcb2649).

Each piece feeds the same weights, inputs and random draws to the reference's own objects, taken from a real
``Runner`` for the Push configuration (:func:`parity_common.reference_runner`), and to the pieces the FetchPush
recipe builds for ``--preset reference`` (``recipes/edail_fetchpush.py`` ``CONFIG`` + the preset, through
``recipes/edail_common/build.py``), then compares the outputs:

1. :func:`gae_rows`: GAE value targets and normalised advantages of one env over 12 steps that contain a
   time-limit end and a success end (reference ``RolloutStorage.compute_returns`` / ``compute_advantages``;
   ours ``PPOUpdater.compute_advantage``).
2. :func:`update_rows`: on one identical 4,096-frame batch, the log-probs and values, GAE, the PPO losses, the
   clipped gradients and the parameters after one optimiser step (one epoch, one minibatch = the whole batch,
   so the sampling order cannot matter); then several such steps with the ratio and value clips active, at the
   configuration's clip range 0.2 and at 0.1.
3. :func:`init_rows`: the initial policy weights' scheme: per layer the orthogonal gain (singular values),
   the biases, the log-std, the layer shapes and activations.
4. :func:`lr_rows`: the PPO learning rate at every update of a 5e6-frame run at 4,096 frames per update.
5. :func:`steps_rows`: optimiser steps and minibatch size per update, whether each epoch visits every frame
   once, and updates per run.

Tolerances are float32 round-off: 1e-6 of the magnitude compared, or, where the two codes sum the batch in a
different order (gradients, parameters after Adam steps), twice the reference's own difference when only the
order of the frames in its minibatch changes.

Importing the reference replaces ``torch.distributions.Normal.entropy`` process-wide (``rlf/rl/distributions.py``
L36-37); our update runs with torch's own (:func:`torch_normal_entropy`), as it does outside this harness.

Reference files (paths in its repository): ``rl-toolkit/rlf/algos/on_policy/ppo.py``,
``rl-toolkit/rlf/storage/rollout_storage.py``, ``rl-toolkit/rlf/algos/base_net_algo.py``,
``rl-toolkit/rlf/algos/base_algo.py``, ``rl-toolkit/rlf/policies/actor_critic/dist_actor_critic.py``,
``rl-toolkit/rlf/rl/model.py``, ``rl-toolkit/rlf/rl/distributions.py``, ``edail/get_policy.py``.
Ours: ``src/edail_trl/ppo.py``, ``src/edail_trl/policies.py``, ``recipes/edail_common/build.py`` and ``loop.py``.

Every reference object a piece changes (policy weights, optimiser state and lr, arguments, the torch RNG) is
put back afterwards, so other parity pieces can share the runner.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import re
import warnings
from typing import Any, Callable, Iterator

import torch
from tensordict import TensorDict
from torch import nn

from parity_common import WEIGHT_MAP, Row

from edail_common.build import OBS, Components, build_components, build_ppo
from edail_common.config import Config, apply_preset
from edail_common.entry import recipe_defaults
from edail_trl.envs import make_env

SEED = 0



# ----------------------------------------------------------------------------------------------- both sides
def recipe_config(**overrides: Any) -> Config:
    """The FetchPush recipe's config under ``--preset reference``, with ``overrides`` (flat names)."""
    cfg = apply_preset(recipe_defaults("fetchpush")[0], "reference")  # the recipe's CONFIG: Table I for Push
    return cfg.replace(**overrides) if overrides else cfg


@functools.lru_cache(maxsize=None)
def _task_shapes(task: str) -> tuple[int, int, Any]:
    """(obs_dim, act_dim, action_spec) of the task's env, read as ``loop.train`` reads them."""
    env = make_env(task, num_envs=2, seed=SEED)
    try:
        return env.observation_spec[OBS].shape[-1], env.action_spec.shape[-1], env.action_spec.clone()
    finally:
        env.close()


def our_components(cfg: Config) -> Components:
    """What ``loop.train`` builds from ``cfg`` (actor, critic, PPO updater, ...), with a fixed torch seed."""
    obs_dim, act_dim, spec = _task_shapes(cfg.task)
    torch.manual_seed(SEED)
    return build_components(cfg, obs_dim, act_dim, spec)


def _our_params(comps: Components) -> dict[str, nn.Parameter]:
    """Our parameters under the reference's names."""
    nets = {"actor": dict(comps.actor.named_parameters()), "critic": dict(comps.critic.named_parameters())}
    return {ref: nets[which][ours] for ref, (which, ours) in WEIGHT_MAP.items()}


def load_reference_weights(policy: nn.Module, comps: Components) -> None:
    """Copy the reference policy's weights into our actor and critic (every parameter on both sides mapped)."""
    ref = dict(policy.named_parameters())
    ours = _our_params(comps)
    n_ours = len(list(comps.actor.parameters())) + len(list(comps.critic.parameters()))
    assert set(ref) == set(WEIGHT_MAP) and n_ours == len(WEIGHT_MAP), (sorted(ref), n_ours)
    with torch.no_grad():
        for name, p in ours.items():
            p.copy_(ref[name].reshape(p.shape))


def keeps_rng(piece: Callable[[Any], list[Row]]) -> Callable[[Any], list[Row]]:
    """Run a piece in a forked torch RNG: its seeding leaves the caller's random stream as it was."""
    @functools.wraps(piece)
    def run(runner: Any) -> list[Row]:
        with torch.random.fork_rng():
            return piece(runner)
    return run


def _max_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach().double() - b.detach().double().reshape(a.shape)).abs().max())


def _scale(t: torch.Tensor) -> float:
    """Tolerance scale for float32 round-off: 1, or the largest magnitude compared when above 1."""
    return max(1.0, float(t.abs().max()))


# ------------------------------------------------------------------------------------------------ reference
def reference_ppo(runner: Any) -> Any:
    """The PPO agent updater among the runner's (nested) modules."""
    from rlf.algos.on_policy.ppo import PPO

    stack = [runner.updater]
    while stack:
        algo = stack.pop()
        if isinstance(algo, PPO):
            return algo
        stack.extend(getattr(algo, "modules", []))
    raise LookupError("no rlf PPO module in runner.updater")


@contextlib.contextmanager
def reference_kept(runner: Any) -> Iterator[Any]:
    """Yield the reference PPO module; afterwards put back what the pieces change in it (policy weights and
    gradients, optimiser state and lr, its argument dict, its lr horizon, the runner's args, the torch RNG)."""
    ppo = reference_ppo(runner)
    opt = ppo._optimizers["actor_opt"][0]
    policy_state = copy.deepcopy(runner.policy.state_dict())
    opt_state = copy.deepcopy(opt.state_dict())
    arg_vars, lr_updates, args = ppo.arg_vars, getattr(ppo, "lr_updates", None), dict(vars(runner.args))
    with torch.random.fork_rng():
        try:
            yield ppo
        finally:
            runner.policy.load_state_dict(policy_state)
            for p in runner.policy.parameters():
                p.grad = None
            opt.load_state_dict(opt_state)
            ppo.arg_vars, ppo.lr_updates = arg_vars, lr_updates
            vars(runner.args).clear()
            vars(runner.args).update(args)


def reference_storage(runner: Any, num_steps: int, num_envs: int) -> Any:
    """An empty rollout storage made by the reference's own factory (``OnPolicy.get_storage_buffer``) for
    ``num_steps`` x ``num_envs``, with the runner's other arguments."""
    args = copy.copy(runner.args)
    args.num_steps, args.num_processes = num_steps, num_envs
    return reference_ppo(runner).get_storage_buffer(runner.policy, runner.envs, args)


# ----------------------------------------------------------------------------------------------- rollouts
@dataclasses.dataclass
class Rollout:
    """A rollout of ``N`` envs over ``T`` steps, in the reference's time-major layout.

    ``obs[t]`` is the observation step ``t`` acts on (after the auto-reset where an episode ended at ``t-1``),
    ``obs[T]`` the one the rollout stops at; ``final_obs[t]`` the observation step ``t`` ends in: ``obs[t+1]``,
    except at an episode end, where it is that episode's last observation. ``success`` ends an episode at the
    goal, ``timeout`` at the 60-step time limit.
    """

    obs: torch.Tensor  # [T+1, N, F]
    final_obs: torch.Tensor  # [T, N, F]
    reward: torch.Tensor  # [T, N]
    success: torch.Tensor  # [T, N] bool
    timeout: torch.Tensor  # [T, N] bool

    @property
    def done(self) -> torch.Tensor:
        return self.success | self.timeout


def _rollout(reward: torch.Tensor, success: torch.Tensor, timeout: torch.Tensor, obs_dim: int,
             gen: torch.Generator) -> Rollout:
    T, N = reward.shape
    obs = torch.randn(T + 1, N, obs_dim, generator=gen)
    final_obs = obs[1:].clone()
    ended = success | timeout
    # an ended episode's last observation is not the next step's (reset) observation
    final_obs[ended] = 3.0 * torch.randn(int(ended.sum()), obs_dim, generator=gen)
    return Rollout(obs, final_obs, reward, success, timeout)


def fill_reference(runner: Any, storage: Any, ro: Rollout) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the reference's collection bookkeeping on ``ro``: actions, log-probs and values from
    ``policy.get_action`` (as ``Runner.training_iter``, ``rlf/rl/runner.py`` L41-75, calls it), then
    ``storage.insert``, whose ``compute_masks`` turns ``done`` and the infos into ``masks`` / ``bad_masks``.
    The infos carry no ``bad_transition``: the runner's Fetch wrapper stack has no ``TimeLimitMask``
    (see :func:`fetch_wrappers`). Returns the actions ``[T, N, A]`` and log-probs ``[T, N, 1]``."""
    import rlf.rl.utils as rutils

    T, N = ro.reward.shape
    key = runner.args.policy_ob_key
    goal = torch.zeros(N, 3)

    def obs_at(t: int) -> dict[str, torch.Tensor]:
        return {"achieved_goal": goal, "desired_goal": goal, key: ro.obs[t]}

    storage.init_storage(obs_at(0))
    storage.set_traj_done_callback(lambda trajs: None)  # the runner's goes to the updater; not wanted here
    actions, log_probs = [], []
    for t in range(T):
        obs = storage.get_obs(t)
        with torch.no_grad():
            ac = runner.policy.get_action(rutils.get_def_obs(obs, key), rutils.get_other_obs(obs),
                                          storage.get_hidden_state(t), storage.get_masks(t), None)
        infos = [{} for _ in range(N)]
        storage.insert(obs, obs_at(t + 1), ro.reward[t].unsqueeze(-1), ro.done[t].unsqueeze(-1), infos, ac)
        actions.append(ac.action)
        log_probs.append(ac.action_log_probs)
    return torch.stack(actions), torch.stack(log_probs)


def our_batch(ro: Rollout, actions: torch.Tensor, log_probs: torch.Tensor) -> TensorDict:
    """``ro`` as our collector hands it to ``PPOUpdater.update``: ``[N, T]``, the keys of ``make_env``
    (FetchPush: ``terminated`` at the success, ``truncated`` at the time limit, ``done`` = either)."""
    flags = lambda x: x.T.unsqueeze(-1)  # noqa: E731  [T, N] -> [N, T, 1]
    return TensorDict({
        OBS: ro.obs[:-1].transpose(0, 1),
        "action": actions.transpose(0, 1),
        "action_log_prob": log_probs.transpose(0, 1).squeeze(-1),
        "next": {OBS: ro.final_obs.transpose(0, 1), "reward": flags(ro.reward), "done": flags(ro.done),
                 "terminated": flags(ro.success), "truncated": flags(ro.timeout), "success": flags(ro.success)},
    }, batch_size=[ro.reward.shape[1], ro.reward.shape[0]])


def our_timeout_flags(task: str) -> tuple[int, dict[str, bool]]:
    """The length of an episode of our env under zero actions (the block stays put: no success) and the end
    flags of its last step."""
    env = make_env(task, num_envs=1, seed=SEED)
    try:
        zero = torch.zeros(env.action_spec.shape)
        td = env.rollout(1000, policy=lambda td: td.set("action", zero))
    finally:
        env.close()
    last = td[-1]["next"]
    return len(td), {k: bool(last[k]) for k in ("done", "terminated", "truncated", "success")}


def fetch_wrappers(runner: Any) -> list[str]:
    """The class names of the runner's first training env, outermost first."""
    venv = runner.envs
    while hasattr(venv, "venv"):
        venv = venv.venv
    env, chain = venv.envs[0], []
    while env is not None:
        chain.append(type(env).__name__)
        env = getattr(env, "env", None)
    return chain


# ---------------------------------------------------------------------------------------- 1. GAE targets
@keeps_rng
def gae_rows(runner: Any) -> list[Row]:
    """One env, 12 steps: a time-limit end after step 3, a success end after step 8, cut mid-episode after
    step 11. Rewards are hand-chosen; values are the reference critic's (copied into ours) on random
    observations, so each code takes its values through its own critic."""
    reward = torch.tensor([0.5, -0.2, 0.3, 0.9, 0.1, -0.4, 0.2, 0.6, 1.5, -0.3, 0.4, 0.2]).unsqueeze(-1)
    timeout = torch.zeros(12, 1, dtype=torch.bool)
    success = torch.zeros(12, 1, dtype=torch.bool)
    timeout[3], success[8] = True, True
    cfg = recipe_config()
    comps = our_components(cfg)
    obs_dim = _task_shapes(cfg.task)[0]
    with reference_kept(runner) as ppo:
        torch.manual_seed(SEED)
        ro = _rollout(reward, success, timeout, obs_dim, torch.Generator().manual_seed(SEED))
        storage = reference_storage(runner, 12, 1)
        actions, log_probs = fill_reference(runner, storage, ro)
        ppo._compute_returns(storage)  # the reference: V(obs[T]) bootstraps the cut, then compute_returns
        ref_returns = storage.returns[:-1].squeeze(-1).T  # [1, 12]
        ref_adv = storage.compute_advantages().squeeze(-1).T
        load_reference_weights(runner.policy, comps)

    batch = our_batch(ro, actions, log_probs)
    comps.ppo.compute_advantage(batch)
    targets, adv = batch["value_target"].squeeze(-1), batch["advantage"].squeeze(-1)

    # what a bootstrapped time limit (--bootstrap-truncation true) would give: shows the row can see it
    boot = build_ppo(cfg.replace(bootstrap_truncation=True), comps.actor, comps.critic)
    boot_targets = boot.compute_advantage(our_batch(ro, actions, log_probs))["value_target"].squeeze(-1)
    timeout_gap = float((boot_targets - ref_returns).abs()[0, 3])
    chain = " > ".join(fetch_wrappers(runner))
    steps, flags = our_timeout_flags(cfg.task)
    masks = f"masks {storage.masks[1:].flatten().int().tolist()}, bad_masks all 1: {bool(storage.bad_masks.all())}"
    return [
        Row("1 GAE value targets, timeout + success", _max_diff(ref_returns, targets),
            1e-6 * _scale(ref_returns),
            f"reference returns[:-1] vs our value_target over 12 steps; both codes stop at the time limit and the "
            f"success (Deviations rows 1 and 3): the runner's wrappers are {chain}, no TimeLimitMask, so the "
            f"reference's {masks}; our env ends its {steps}-step episode with {flags}, and ours "
            f"(bootstrap_truncation=False) reads ('next','done') as the terminal. With "
            f"--bootstrap-truncation true the timeout step's target would differ by {timeout_gap:.3f}"),
        Row("1 GAE normalised advantages, timeout + success", _max_diff(ref_adv, adv), 1e-6 * _scale(ref_adv),
            "reference compute_advantages() vs our advantage: both (A - mean) / (std + 1e-5), unbiased std over "
            "the whole rollout (rollout_storage.py L235-239; ppo.py compute_advantage)"),
    ]


# ----------------------------------------------------------------------------------- 2. losses and steps
def _push_rollout(obs_dim: int, T: int, N: int, gen: torch.Generator) -> Rollout:
    """A rollout of the Push shape: episodes end at the 60-step limit or, with probability 0.03 a step, at
    the goal; each env starts somewhere inside an episode."""
    age = torch.randint(0, 60, (N,), generator=gen)
    success = torch.zeros(T, N, dtype=torch.bool)
    timeout = torch.zeros(T, N, dtype=torch.bool)
    for t in range(T):
        age += 1
        success[t] = torch.rand(N, generator=gen) < 0.03
        timeout[t] = age >= 60
        age[success[t] | timeout[t]] = 0
    reward = torch.randn(T, N, generator=gen)
    return _rollout(reward, success, timeout, obs_dim, gen)


@dataclasses.dataclass
class UpdateResult:
    """What one code's PPO update gave: the mean losses over its steps (each taken before its step), the last
    step's gradients (after clipping), the parameters before and their change, under the reference's names."""

    actor_loss: float
    value_loss: float  # as it enters the total loss (the reference's value_loss x value_loss_coef)
    entropy: float
    grads: dict[str, torch.Tensor]
    before: dict[str, torch.Tensor]
    deltas: dict[str, torch.Tensor]


def _reference_update(runner: Any, storage: Any, epochs: int, lr: float, seed: int,
                      **args: Any) -> UpdateResult:
    """The reference's ``PPO.update`` on a copy of ``storage`` with ``epochs`` x 1 minibatch at ``lr`` (and any
    other ``args``), from the runner's policy and a fresh optimiser state (put back afterwards); ``seed`` drives
    its minibatch sampler."""
    with reference_kept(runner) as ppo:
        ppo.arg_vars = {**ppo.arg_vars, "num_epochs": epochs, "num_mini_batch": 1, **args}
        for group in ppo._optimizers["actor_opt"][0].param_groups:
            group["lr"] = lr
        before = {k: p.detach().clone() for k, p in runner.policy.named_parameters()}
        torch.manual_seed(seed)
        log = ppo.update(copy.deepcopy(storage))
        after = dict(runner.policy.named_parameters())
        return UpdateResult(log["actor_loss"], log["value_loss"] * ppo._arg("value_loss_coef"),
                            log["dist_entropy"], {k: p.grad.detach().clone() for k, p in after.items()}, before,
                            {k: after[k].detach() - before[k] for k in after})


@contextlib.contextmanager
def torch_normal_entropy() -> Iterator[None]:
    """torch's own ``Normal.entropy`` for the duration. Importing the reference's ``rlf/rl/distributions.py``
    (L36-37) replaces ``torch.distributions.Normal.entropy`` process-wide by its sum over the last dim; our
    ``IndependentNormal`` (an ``Independent(Normal, 1)``) sums that dim itself, so under the patch our entropy
    would come out summed over the whole batch. Our code never runs with the patch outside this harness."""
    import rlf.rl.distributions as rlf_dist

    patched = torch.distributions.Normal.entropy
    torch.distributions.Normal.entropy = rlf_dist.normal_entropy  # the original, kept there by the patch
    try:
        yield
    finally:
        torch.distributions.Normal.entropy = patched


def _our_update(comps: Components, batch: TensorDict) -> tuple[UpdateResult, dict[str, float]]:
    """``PPOUpdater.update`` on ``batch``; also returns its metrics."""
    params = _our_params(comps)
    before = {k: p.detach().clone() for k, p in params.items()}
    torch.manual_seed(SEED + 1)
    with torch_normal_entropy():
        m = comps.ppo.update(batch)
    result = UpdateResult(m["loss_objective"], m["loss_critic"], m["entropy"],
                          {k: p.grad.detach().clone() for k, p in params.items()}, before,
                          {k: p.detach() - before[k] for k, p in params.items()})
    return result, m


@dataclasses.dataclass
class UpdateDiff:
    """Largest differences between two updates, and the magnitudes they are judged against."""

    losses: float  # actor, value and entropy terms
    grad: float
    delta: float
    worst_grad: str  # the parameters where grad / delta differ most
    worst_delta: str
    grad_max: float
    param_max: float


def _compare_update(a: UpdateResult, b: UpdateResult) -> UpdateDiff:
    grad = {k: _max_diff(a.grads[k], b.grads[k]) for k in WEIGHT_MAP}
    delta = {k: _max_diff(a.deltas[k], b.deltas[k]) for k in WEIGHT_MAP}
    losses = max(abs(a.actor_loss - b.actor_loss), abs(a.value_loss - b.value_loss), abs(a.entropy - b.entropy))
    return UpdateDiff(losses, max(grad.values()), max(delta.values()), max(grad, key=grad.get),
                      max(delta, key=delta.get), max(float(g.abs().max()) for g in a.grads.values()),
                      max(float(p.abs().max()) for p in a.before.values()))


F32_EPS = torch.finfo(torch.float32).eps


def _tol(floor: float, scale: float) -> float:
    """Round-off allowance: twice the reference's own difference when only the order of the frames in its
    minibatch changes (``floor``), and at least two float32 ulps of ``scale``."""
    return max(2.0 * floor, 2.0 * F32_EPS * scale)


@keeps_rng
def update_rows(runner: Any) -> list[Row]:
    """One 128-step x 32-env batch (the Push shape), identical for both codes: observations, rewards and
    episode ends drawn here; actions, old log-probs and values from the reference policy at collection. Each
    reference update starts from the runner's untouched policy and a fresh optimiser state, as ours does; it
    runs twice with different sampler seeds, which only reorders the frames, to measure its round-off floor.
    Last, the clipped steps again with a clip range of 0.1 instead of the Push configuration's 0.2."""
    cfg = recipe_config()
    obs_dim = _task_shapes(cfg.task)[0]
    T, N = runner.args.num_steps, cfg.env.num_envs
    with reference_kept(runner) as ppo:
        torch.manual_seed(SEED)
        ro = _push_rollout(obs_dim, T, N, torch.Generator().manual_seed(SEED))
        storage = reference_storage(runner, T, N)
        actions, log_probs = fill_reference(runner, storage, ro)
        eps = ppo._arg("eps")
    values = storage.value_preds[:-1].clone()
    rows: list[Row] = []

    # log-probs and values of the batch, each code on its own networks with the same weights
    one = our_components(cfg.replace(ppo_epochs=1, ppo_minibatches=1))
    load_reference_weights(runner.policy, one)
    batch = our_batch(ro, actions, log_probs)
    with torch.no_grad():
        td = batch.select(OBS, "action").clone()
        our_logp = one.actor.get_dist(td).log_prob(td["action"])
        our_v = one.critic(td)["state_value"]
    rows.append(Row("2 log-prob and value of the batch", max(
        _max_diff(log_probs.squeeze(-1).T, our_logp), _max_diff(values.squeeze(-1).T, our_v.squeeze(-1))), 1e-6,
        "reference get_action at collection vs our actor's IndependentNormal log_prob (summed over the 3 action "
        "dims) and critic on the same observations and actions"))

    # GAE of the whole batch, computed once before the epochs by both
    with reference_kept(runner) as ppo:
        gae_storage = copy.deepcopy(storage)
        ppo._compute_returns(gae_storage)
        ref_returns = gae_storage.returns[:-1].squeeze(-1).T
        ref_adv = gae_storage.compute_advantages().squeeze(-1).T
    gae = one.ppo.compute_advantage(batch.clone())
    ends = f"{int(ro.timeout.sum())} timeouts, {int(ro.success.sum())} successes"
    rows.append(Row("2 GAE value targets, 4,096-frame batch", _max_diff(ref_returns, gae["value_target"].squeeze(-1)),
                    1e-6 * _scale(ref_returns), f"128 steps x 32 envs with {ends}"))
    rows.append(Row("2 GAE normalised advantages, 4,096-frame batch",
                    _max_diff(ref_adv, gae["advantage"].squeeze(-1)), 1e-6 * _scale(ref_adv),
                    "(A - mean) / (std + 1e-5) over the whole rollout in both"))

    # one optimiser step: 1 epoch x 1 minibatch = the whole batch
    ref = _reference_update(runner, storage, epochs=1, lr=cfg.ppo.lr, seed=SEED + 1)
    floor = _compare_update(ref, _reference_update(runner, storage, epochs=1, lr=cfg.ppo.lr, seed=SEED + 3))
    ours, m = _our_update(one, our_batch(ro, actions, log_probs))
    d = _compare_update(ref, ours)
    clipped = "clipped" if m["grad_norm"] > cfg.ppo.max_grad_norm else "not clipped"
    rows += [
        Row("2 actor loss, one step", abs(ref.actor_loss - ours.actor_loss), 1e-6,
            f"{ref.actor_loss:.4g}: -min(r A, clip(r, 0.8, 1.2) A).mean() on the normalised advantages "
            f"(ppo.py L28-33); r = 1 on the first step, as in the loop"),
        Row("2 value loss, one step", abs(ref.value_loss - ours.value_loss), 1e-6 * max(1.0, abs(ref.value_loss)),
            f"{ref.value_loss:.6g} as it enters the loss: reference 0.5 * 0.5 * max((V-R)^2, (V_old + clip(V - "
            f"V_old, +-0.2) - R)^2).mean() (ppo.py L35-47), ours ClipPPOLoss critic_coeff 0.25, clip_value 0.2"),
        Row("2 entropy, one step", abs(ref.entropy - ours.entropy), 1e-6,
            f"{ref.entropy:.6g} (analytic, summed over the action dims); weight 0.001 in both"),
        Row("2 gradients after clipping, one step", d.grad, _tol(floor.grad, d.grad_max),
            f"all 13 parameters, largest diff in {d.worst_grad}, largest |grad| {d.grad_max:.3g}; pre-clip norm "
            f"{m['grad_norm']:.4g}, {clipped} (clip_grad_norm_ {cfg.ppo.max_grad_norm:g} over all actor + critic "
            f"parameters in both); reference vs itself reordered: {floor.grad:.2g}"),
        Row("2 parameters after one Adam step", d.delta, _tol(floor.delta, d.param_max),
            f"max |delta theta_ref - delta theta_ours| (in {d.worst_delta}), largest |theta| {d.param_max:.2f}; "
            f"each weight moves by ~lr = {cfg.ppo.lr:g}; Adam eps {eps:g} (reference args.eps) "
            f"and {one.ppo.optimizer.defaults['eps']:g} (ours); reference vs itself reordered: {floor.delta:.2g}"),
    ]

    # several steps with both clips active: the batch's old log-probs shifted as if from an older policy, and a
    # larger lr (the same for both codes) so that the value clip engages in the later epochs
    epochs, lr = 4, 3e-3
    shift = 0.3 * torch.randn(log_probs.shape, generator=torch.Generator().manual_seed(SEED + 2))
    shifted = copy.deepcopy(storage)
    shifted.action_log_probs += shift
    ref_k = _reference_update(runner, shifted, epochs=epochs, lr=lr, seed=SEED + 1)
    floor_k = _compare_update(ref_k, _reference_update(runner, shifted, epochs=epochs, lr=lr, seed=SEED + 3))
    many = our_components(cfg.replace(ppo_epochs=epochs, ppo_minibatches=1, ppo_lr=lr))
    load_reference_weights(runner.policy, many)
    ours_k, mk = _our_update(many, our_batch(ro, actions, log_probs + shift))
    d_k = _compare_update(ref_k, ours_k)
    moved = max(float(v.abs().max()) for v in ref_k.deltas.values())
    rows += [
        Row(f"2 losses, {epochs} steps with clipping", d_k.losses, _tol(floor_k.losses, 1.0),
            f"actor, value, entropy: means over the {epochs} steps (whole batch each), lr {lr:g}, old log-probs "
            f"+ N(0, 0.3^2); ours saw ratio-clip fraction {mk['clip_fraction']:.3f}, value-clip fraction "
            f"{mk.get('value_clip_fraction', float('nan')):.3f} (means over the steps); reference vs itself "
            f"reordered: {floor_k.losses:.2g}"),
        Row(f"2 parameters after {epochs} Adam steps with clipping", d_k.delta, _tol(floor_k.delta, d_k.param_max),
            f"max |delta theta_ref - delta theta_ours| (in {d_k.worst_delta}); reference vs itself reordered: "
            f"{floor_k.delta:.2g}; largest |delta theta| {moved:.3g}"),
    ]

    # the same with a clip range other than the Push configuration's 0.2: the reference clips the ratio and the
    # value with the one clip_param (ppo.py L30-38); the recipe's flag is documented as both
    clip = 0.1
    ref_c = _reference_update(runner, shifted, epochs=epochs, lr=lr, seed=SEED + 1, clip_param=clip)
    other = our_components(cfg.replace(ppo_epochs=epochs, ppo_minibatches=1, ppo_lr=lr, clip_epsilon=clip))
    load_reference_weights(runner.policy, other)
    ours_c, _ = _our_update(other, our_batch(ro, actions, log_probs + shift))
    d_c = _compare_update(ref_c, ours_c)
    loss = other.ppo.loss
    rows.append(Row(f"2 losses, {epochs} steps, --clip-epsilon {clip:g}", d_c.losses, _tol(floor_k.losses, 1.0),
                    f"as above with clip {clip:g} (reference --clip-param); ours clips the ratio at "
                    f"{float(loss.clip_epsilon):g} and the value at {float(loss.clip_value):g} (build.py build_ppo "
                    f"passes --clip-epsilon as both, as the reference's one clip_param)"))
    return rows


# ---------------------------------------------------------------------------------------- 3. initial weights
def _layers(modules: list[nn.Module]) -> list[tuple[str, ...]]:
    return [(type(m).__name__, *(map(str, (m.in_features, m.out_features)) if isinstance(m, nn.Linear) else ()))
            for m in modules]


def fresh_reference_policy(runner: Any, seed: int = SEED) -> nn.Module:
    """A new reference policy, built as ``RunSettings.create_runner`` builds the runner's (``get_ppo_policy``,
    then ``init`` on the envs' spaces; run_settings.py L192, L228-229), independent of the runner's state."""
    from edail.get_policy import get_ppo_policy

    torch.manual_seed(seed)
    policy = get_ppo_policy(runner.args.env_name, runner.args)
    policy.init(runner.envs.observation_space, runner.envs.action_space, runner.args)
    return policy


@keeps_rng
def init_rows(runner: Any) -> list[Row]:
    """A freshly built reference policy against a freshly built one of ours (different random draws)."""
    comps = our_components(recipe_config())
    policy, ours = fresh_reference_policy(runner), _our_params(comps)
    ref = dict(policy.named_parameters())
    weights = [k for k in WEIGHT_MAP if k.endswith("weight")]
    gains = {}
    for k in weights:
        sv_ref = torch.linalg.svdvals(ref[k].detach().double())
        sv_ours = torch.linalg.svdvals(ours[k].detach().double())
        gains[k] = (float(sv_ref.mean()), float(sv_ours.mean()),
                    float(sv_ref.max() - sv_ref.min()), float(sv_ours.max() - sv_ours.min()))
    gain_diff = max(abs(g[0] - g[1]) for g in gains.values())
    spread = max(max(g[2], g[3]) for g in gains.values())
    listed = ", ".join(f"{k.rsplit('.', 1)[0]} {g[0]:.4f}/{g[1]:.4f}" for k, g in gains.items())
    biases = [k for k in WEIGHT_MAP if k.endswith("bias")]
    bias_diff = max(_max_diff(ref[k], ours[k]) for k in biases)
    bias_abs = max(max(float(ref[k].detach().abs().max()), float(ours[k].detach().abs().max())) for k in biases)
    logstd = _max_diff(ref["dist.logstd"], ours["dist.logstd"])

    actor_net = comps.actor.module[0].module
    critic_net = comps.critic.module
    ref_layers = _layers([*policy.actor.net, policy.dist.fc_mean, *policy.critic.net, policy.critic_head])
    our_layers = _layers([*actor_net.body, actor_net.mean, *critic_net.body, critic_net.head])
    mismatched = sum(a != b for a, b in zip(ref_layers, our_layers)) + abs(len(ref_layers) - len(our_layers))
    return [
        Row("3 init: orthogonal gain per layer", gain_diff, 1e-5,
            f"mean singular value, reference/ours: {listed} (hidden sqrt 2, mean head 1, value head sqrt 2: "
            f"rl/model.py L22-25, distributions.py L64-66); largest spread of the singular values within a layer "
            f"{spread:.1e} (orthogonal)"),
        Row("3 init: biases and log-std", max(bias_diff, logstd), 0.0,
            f"all biases 0 (largest |bias| {bias_abs:g}); log-std 0 in both (std 1), reference shape "
            f"{tuple(ref['dist.logstd'].shape)}, ours {tuple(ours['dist.logstd'].shape)}"),
        Row("3 init: layer shapes and activations", float(mismatched), 0.0,
            f"mismatched layers; actor then critic: {' '.join('-'.join(layer) for layer in ref_layers)}; separate "
            f"actor and critic trunks, no shared base (PassThroughBase) in the reference"),
    ]


# ------------------------------------------------------------------------------------------- 4. lr schedule
def _reference_updates_per_run(runner: Any, ppo: Any, num_envs: int) -> int:
    """``get_num_updates()`` (base_algo.py L96-108) with the Push configuration's ``num_envs`` (the runner
    here has fewer); also the lr horizon (base_net_algo.py L32-34, ``lr_env_steps`` unset)."""
    runner.args.num_processes = num_envs
    assert ppo._arg("lr_env_steps") is None and ppo._arg("linear_lr_decay")
    return ppo.get_num_updates()


def _our_updates_per_run(cfg: Config) -> int:
    """Iterations ``loop.train`` runs: it collects until ``frames >= total_frames`` (loop.py ``while frames <
    cfg.total_frames``)."""
    frames = iterations = 0
    while frames < cfg.total_frames:
        frames += cfg.env.frames_per_batch
        iterations += 1
    return iterations


def reference_lrs(runner: Any) -> list[float]:
    """The reference's PPO lr at every update it runs: ``pre_update(k)`` -> ``linear_lr_schedule``
    (base_net_algo.py L78-82, algos/utils.py L77-80) on its own optimiser."""
    with reference_kept(runner) as ppo:
        ppo.lr_updates = n_ref = _reference_updates_per_run(runner, ppo, recipe_config().env.num_envs)
        opt = ppo._optimizers["actor_opt"][0]
        lrs = []
        for k in range(n_ref):
            ppo.pre_update(k)
            lrs.append(opt.param_groups[0]["lr"])
    return lrs


def our_lrs(cfg: Config) -> tuple[list[float], int]:
    """Our PPO lr at every update ``loop.train`` runs for ``cfg``, stepping the scheduler as
    ``PPOUpdater.update`` does after each update; and the decay horizon ``build_ppo`` gave it."""
    ppo = our_components(cfg).ppo
    lrs = []
    with warnings.catch_warnings():  # no optimiser step is taken here, on purpose
        warnings.filterwarnings("ignore", message=re.escape("Detected call of `lr_scheduler.step()` before"))
        for _ in range(_our_updates_per_run(cfg)):
            lrs.append(ppo.lr)
            ppo.scheduler.step()
    return lrs, int(ppo.total_updates)


@keeps_rng
def lr_rows(runner: Any) -> list[Row]:
    cfg = recipe_config()
    ref = reference_lrs(runner)
    ours, horizon = our_lrs(cfg)
    n = min(len(ref), len(ours))
    diff = [abs(a - b) for a, b in zip(ref[:n], ours[:n])]
    worst = max(range(n), key=diff.__getitem__)
    extra = f"; ours runs {len(ours) - len(ref)} more update(s), the last at lr {ours[-1]:.3g}" \
        if len(ours) > len(ref) else ""
    # the same schedule over the reference's horizon: what remains is the formula's round-off
    same, _ = our_lrs(cfg.replace(total_frames=len(ref) * cfg.env.frames_per_batch))
    same_diff = max(abs(a - b) for a, b in zip(ref, same))
    return [Row("4 PPO lr at every update", max(diff), 1e-6 * ref[0],
                f"updates 0..{n - 1}: reference lr * (1 - k / {len(ref)}) (horizon floor(5e6 / (128 * 32)), "
                f"base_algo.py L104-108), ours lr * (1 - k / {horizon}) (ceil(5e6 / 4096), build.py build_ppo); "
                f"largest at k = {worst}: {ref[worst]:.4g} vs {ours[worst]:.4g}{extra}. With our horizon set to "
                f"{len(ref)} the two agree to {same_diff:.1e}. No Deviations row covers it")]


# --------------------------------------------------------------------------------------- 5. steps per update
def _each_frame_once(epochs: list[list[torch.Tensor]], n: int) -> int:
    """How many epochs do not visit each of the ``n`` frames exactly once."""
    return sum(not torch.equal(torch.cat(e).long().sort().values, torch.arange(n)) for e in epochs)


@keeps_rng
def steps_rows(runner: Any) -> list[Row]:
    """The reference's minibatch generator on an empty 128 x 32 storage whose observations carry their frame
    index (so the samples say which frames they hold), and our ``PPOUpdater.minibatches`` on 4,096 indices."""
    cfg = recipe_config()
    obs_dim = _task_shapes(cfg.task)[0]
    n = cfg.env.frames_per_batch
    with reference_kept(runner) as ppo:
        T, epochs = ppo.args.num_steps, ppo._arg("num_epochs")
        storage = reference_storage(runner, T, cfg.env.num_envs)
        storage.obs[runner.args.policy_ob_key][:-1].view(-1, obs_dim)[:, 0] = torch.arange(n, dtype=torch.float32)
        adv = storage.compute_advantages()
        # PPO.update makes one generator per epoch (ppo.py L17-21)
        ref = [[b["state"][:, 0] for b in storage.get_generator(adv, ppo._arg("num_mini_batch"))]
               for _ in range(epochs)]
        n_ref = _reference_updates_per_run(runner, ppo, cfg.env.num_envs)
    sizes = [len(mb) for e in ref for mb in e]
    with torch.random.fork_rng():
        mbs = [mb["i"] for mb in our_components(cfg).ppo.minibatches(TensorDict(i=torch.arange(n), batch_size=[n]))]
    per_epoch = len(mbs) // cfg.ppo.epochs
    ours = [mbs[k:k + per_epoch] for k in range(0, len(mbs), per_epoch)]
    n_ours = _our_updates_per_run(cfg)
    unvisited = _each_frame_once(ref, n), _each_frame_once(ours, n)
    return [
        Row("5 optimiser steps per update", float(abs(len(sizes) - len(mbs))), 0.0,
            f"reference {epochs} epochs x {len(ref[0])} minibatches = {len(sizes)} (feed_forward_generator, "
            f"drop_last); ours {len(ours)} x {per_epoch} = {len(mbs)} (PPOUpdater.minibatches)"),
        Row("5 minibatch size", float(max(abs(a - len(b)) for a, b in zip(sizes, mbs))), 0.0,
            f"reference {sorted(set(sizes))}, ours {sorted(set(len(b) for b in mbs))} frames of {n}"),
        Row("5 epochs not visiting each frame exactly once", float(sum(unvisited)), 0.0,
            f"reference {unvisited[0]} of {len(ref)}, ours {unvisited[1]} of {len(ours)}: both draw a fresh "
            f"permutation per epoch, split into disjoint minibatches"),
        Row("5 PPO updates per 5e6-frame run", float(abs(n_ref - n_ours)), 0.0,
            f"reference {n_ref} = floor(5e6 / 4096) ({n_ref * n:,} frames; rlf/main.py L20, L69), ours {n_ours} "
            f"(loop.py runs while frames < total_frames: {n_ours * n:,} frames). No Deviations row covers it"),
    ]


def rows(runner: Any) -> list[Row]:
    """Every PPO-side parity row, pieces 1-5 in order."""
    return [*gae_rows(runner), *update_rows(runner), *init_rows(runner), *lr_rows(runner), *steps_rows(runner)]
