"""The recipes' evaluation iterator: every env's first episode ends exactly once, at its own step count."""
from __future__ import annotations

import torch
from torchrl.envs import Compose, GymEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import RandomPolicy


from edail_common.evaluation import first_episodes


def _cartpoles(n: int) -> TransformedEnv:
    env = TransformedEnv(SerialEnv(n, lambda: GymEnv("CartPole-v1")), Compose(StepCounter()))
    env.set_seed(3)
    return env


def test_first_episodes_ends_each_env_once_at_its_own_length() -> None:
    torch.manual_seed(0)
    env = _cartpoles(3)
    try:
        steps = list(first_episodes(RandomPolicy(env.action_spec), env))
    finally:
        env.close()
    ends = torch.stack([new for _, new in steps])  # [T, 3]
    assert ends.sum(0).tolist() == [1, 1, 1]  # each env's first episode ends once
    end_step = ends.float().argmax(0)
    for k, t in enumerate(end_step.tolist()):  # the step it ends at is that episode's length
        assert steps[t][0]["next", "step_count"][k].item() == t + 1
    assert len(steps) == end_step.max().item() + 1  # and the iterator stops with the last env's end
    assert len({int(t) for t in end_step}) > 1  # random CartPole episodes differ in length: the test has bite


def test_first_episodes_stops_at_max_steps() -> None:
    env = _cartpoles(2)
    try:
        steps = list(first_episodes(RandomPolicy(env.action_spec), env, max_steps=3))
    finally:
        env.close()
    assert len(steps) == 3 and not torch.stack([new for _, new in steps]).any()


def test_a_caller_that_stops_early_keeps_its_grad_mode() -> None:
    env = _cartpoles(1)
    try:
        steps = first_episodes(RandomPolicy(env.action_spec), env)
        next(steps)
        assert torch.is_grad_enabled()  # the iterator holds no no_grad context while suspended
    finally:
        env.close()
