"""Parity check: the reference's own FetchPush wrapper stack (goal_prox/envs/goal_check.py: GoalFetchInterface,
BlockGripperActionWrapper, GoalCheckerWrapper, EasyObsFetchWrapper over gym.make('FetchPushEnvCustom-v0'), i.e.
the shim) against the project's env (edail_trl.envs.fetch_push.make_gym_env()), same seed, same actions."""
import numpy as np
import refpatches  # noqa: F401  (puts $REF_DIR on the path, applies the patches, registers the ids)
import gym
from goal_prox.envs.goal_check import GoalFetchInterface
from rlf.args import get_default_parser
from edail_trl.envs.fetch_push import make_gym_env
from edail_trl.experts import make_expert

p = get_default_parser()
GoalFetchInterface(None).get_add_args(p)
args, _ = p.parse_known_args(["--env-name", "FetchPushEnvCustom-v0"])
iface = GoalFetchInterface(args)
worst, n_steps, mism_done = 0.0, 0, 0
expert = make_expert('fetchpush')
for seed in range(8):
    use_expert = seed >= 4
    ref = iface.env_trans_fn(iface.create_from_id("FetchPushEnvCustom-v0"), False)
    ref.seed(seed)
    proj = make_gym_env()
    o_ref = ref.reset()["observation"]
    o_proj, _ = proj.reset(seed=seed)
    worst = max(worst, np.abs(o_ref - o_proj).max())
    rng = np.random.default_rng(seed)
    for t in range(60):
        a = expert.act(o_proj, first=t == 0).astype(np.float32) if use_expert else rng.uniform(-1, 1, 3).astype(np.float32)
        ob, r, done, info = ref.step(a)
        o2, r2, term, trunc, info2 = proj.step(a)
        o_proj = o2
        n_steps += 1
        worst = max(worst, np.abs(ob["observation"] - o2).max())
        mism_done += int(done != (term or trunc))
        if done:
            break
    print(f"seed {seed} ({'expert' if use_expert else 'random'}): {t + 1} steps, ref done={done} found_goal={info['ep_found_goal']} "
          f"proj term={term} trunc={trunc} success={bool(info2['success'][0])}")
print(f"max |obs_ref - obs_proj| over {n_steps} steps: {worst:.3g}; done mismatches: {mism_done}")
print("ref obs space:", ref.observation_space)
