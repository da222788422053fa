"""The run-time patches that run the EDAIL reference code (``lipengcheng-nudt/EDAIL``, checked at dcb2649)
unchanged on this project's envs; ``run_reference.py`` runs it, and the harness's tools import this module first.

``REF_DIR`` names the user's checkout of the reference; nothing of it is copied here and none of its files is
edited. Everything below is a run-time patch, applied at import so spawned workers see it too:

1. ``os.add_dll_directory`` (Windows only; ``edail/main.py`` L13 calls it with a Windows MuJoCo path) -> no-op.
2. ``FetchPushEnvCustom-v0`` (``goal_prox/envs/fetch/__init__.py`` L37-41, ``max_episode_steps=60``) points at
   :class:`refshim.fetch_push_old.FetchPushEnvCustom`, an old-gym adapter around this project's
   ``DRAILFetchPushEnv``; the ``TimeLimit(60)`` and the reference's own goal-check/action/observation wrappers stay.
3. Vectorisation (``REFSHIM_VECENV``): ``dummy`` (default; all envs in-process, same auto-reset semantics, and the
   only mode a snapshot can hold), ``fork`` (DRAIL's start method), ``spawn`` (as released: ``shmem_vec_env.py``
   L32).
4. ``MLPConditionDiffusion`` defaults to ``device='cuda'`` (``edail/ddpm/ddpm_condition.py`` L79) and its caller
   passes none; without CUDA the default becomes the CPU.
5. Logging only: every logged row, and every evaluation, is appended to ``REFSHIM_LOG`` (``ref_log.jsonl``) with
   its update index and frame count, plus tau, the exploratory buffer's fill and its gate, which the reference
   never logs.
6. Full-state snapshots (:mod:`resume`): every ``REFH_EVERY`` updates (default 61, ~250k frames) and on
   SIGTERM/SIGINT the whole runner is written to ``REFH_CHECKPOINT`` (``checkpoint.pt``); ``REFH_RESUME=<file>``
   continues from one exactly as if the run had never stopped.
"""
import os
import sys

REF = os.environ.get("REF_DIR") or sys.exit(f"{os.path.basename(sys.argv[0])}: error: set REF_DIR to the reference checkout")
HERE = os.path.dirname(os.path.abspath(__file__))
for p in (os.path.join(REF, "rl-toolkit"), REF, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)
os.environ["PYTHONPATH"] = os.pathsep.join([HERE, REF, os.path.join(REF, "rl-toolkit"), os.environ.get("PYTHONPATH", "")])

if not hasattr(os, "add_dll_directory"):
    os.add_dll_directory = lambda path: None  # patch 1

import gym  # noqa: E402
import goal_prox.envs.fetch  # noqa: E402,F401  registers the goal_prox Fetch ids

gym.envs.registry.env_specs["FetchPushEnvCustom-v0"].entry_point = "refshim.fetch_push_old:FetchPushEnvCustom"  # patch 2

VECENV = os.environ.get("REFSHIM_VECENV", "dummy")
import rlf.rl.envs as _rlf_envs  # noqa: E402
import rlf.baselines.vec_env.shmem_vec_env as _shmem  # noqa: E402

if VECENV == "dummy":
    _rlf_envs.ShmemVecEnv = lambda env_fns, context=None: _rlf_envs.DummyVecEnv(env_fns)  # patch 3
elif VECENV == "fork":
    import multiprocessing as _mp

    class _ForkMP:
        def __getattr__(self, name):
            return getattr(_mp, name)

        @staticmethod
        def get_context(method=None):
            return _mp.get_context("fork")

    _shmem.mp = _ForkMP()
elif VECENV != "spawn":
    raise SystemExit(f"run_reference.py: error: REFSHIM_VECENV must be dummy, fork or spawn, got {VECENV!r}")

import torch  # noqa: E402
import edail.ddpm.ddpm_condition as _ddpm_cond  # noqa: E402

if not torch.cuda.is_available():  # patch 4
    _init = _ddpm_cond.MLPConditionDiffusion.__init__
    _init.__defaults__ = tuple("cpu" if d == "cuda" else d for d in _init.__defaults__)

import reflog  # noqa: E402  patch 5
import resume  # noqa: E402  patch 6

reflog.install(os.environ.get("REFSHIM_LOG", "ref_log.jsonl"))
resume.install(
    checkpoint=os.environ.get("REFH_CHECKPOINT", "checkpoint.pt"),
    every=int(os.environ.get("REFH_EVERY", "61")),
    resume_from=os.environ.get("REFH_RESUME") or None,
    stop_after=int(os.environ["REFH_STOP_AFTER"]) if os.environ.get("REFH_STOP_AFTER") else None,
    snapshots_allowed=VECENV == "dummy",
)
