"""A reference run's log (``ref_log.jsonl`` of ``benchmarks/reference_code/``) in this project's metric names.

The authors' code logs its own keys (``expert_disc_val``, ``dist_entropy``, ...) once per update; the harness adds
the update index, the frame count and what the reference computes but never logs (``shim_*``). Converted,
a reference run reads like one of ours in every log tool (``screening_summary.py``, ``window_means.py``,
``plot_curves.py``, ``compare_logs.py``): :func:`run_logs.read_rows` converts a ``ref_log.jsonl`` it is given.

What each name means on the reference side (``edail/edail.py`` lines at dcb2649):

=========================  ==========================  ===============================================
our metric                 reference key               note
=========================  ==========================  ===============================================
``train/success_rate``     ``shim_success``            episodes that ended during the update, as ours
``train/success_last100``  ``avg_ep_found_goal``       the reference's metric: mean of the last 100
``train/episodes``         ``shim_episodes``           episodes that ended during the update
``train/episode_return``   ``avg_r``                   the env's dense reward, last 100 episodes
``disc/d_expert``          ``shim_d_expert``           expert batch only
``disc/d_exploratory``     ``shim_d_exploratory``      NaN until the gate opens
``disc/d_positive``        ``expert_disc_val``         expert + second positive batch (L333, L443)
``disc/d_agent``           ``agent_disc_val``
``disc/loss``              ``discrim_loss``            BCE(positives, 1) + BCE(agent, 0)
``disc/tau``               ``shim_tau``                clip(mean D(expert), 0.9, 1)
``disc/buffer_size``       ``shim_explore_fill``
``disc/explore_gate_open`` ``shim_allowed``
``ppo/entropy``            ``dist_entropy``
``ppo/loss_critic``        ``value_loss``              times ``value_loss_coef`` 0.5: 0.25 * clipped MSE,
                                                       as our ``critic_coeff * MSE`` (``edail_trl.ppo``)
``ppo/loss_objective``     ``actor_loss``
``time/fps``               ``fps``
``eval/success_rate``      ``eval_train_ep_found_goal`` 10 stochastic episodes every 200 updates
=========================  ==========================  ===============================================

Our logs get the reference's metric too: :func:`with_success_last_episodes` adds ``train/success_last100`` to rows
that lack it, from each iteration's success rate and episode count (the episodes' order inside one iteration is
not logged, so the oldest iteration in the window counts with its mean; exact at iteration boundaries).

>>> rows = from_reference_rows([{"_update": 0, "_frames": 4096, "shim_success": 0.25, "dist_entropy": 4.2},
...                             {"_kind": "eval", "_update": 0, "_frames": 4096, "eval_train_ep_found_goal": 0.1}])
>>> rows[0]["frames"], rows[0]["train/success_rate"], rows[0]["ppo/entropy"], rows[1]["eval/success_rate"]
(4096, 0.25, 4.2, 0.1)
"""
from __future__ import annotations

from typing import Any

TRAIN = {
    "shim_success": "train/success_rate", "avg_ep_found_goal": "train/success_last100",
    "shim_episodes": "train/episodes", "avg_r": "train/episode_return",
    "shim_d_expert": "disc/d_expert", "shim_d_exploratory": "disc/d_exploratory",
    "expert_disc_val": "disc/d_positive", "agent_disc_val": "disc/d_agent", "discrim_loss": "disc/loss",
    "shim_tau": "disc/tau", "shim_explore_fill": "disc/buffer_size", "shim_allowed": "disc/explore_gate_open",
    "dist_entropy": "ppo/entropy", "actor_loss": "ppo/loss_objective",
    "fps": "time/fps",
}
VALUE_LOSS_COEF = 0.5  # rlf/args.py --value-loss-coef; rlf/algos/on_policy/ppo.py L42-47
EVAL = {"eval_train_ep_found_goal": "eval/success_rate", "eval_train_r": "eval/episode_return"}


def is_reference_row(row: dict[str, Any]) -> bool:
    """A row of the harness's log (it has ``_frames``; ours have ``frames``)."""
    return "_frames" in row and "frames" not in row


def from_reference_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each reference row as a row of ours: ``frames`` plus the mapped metrics (see the module docstring)."""
    out = []
    for row in rows:
        names = EVAL if row.get("_kind") == "eval" else TRAIN
        new = {"frames": row["_frames"], **{ours: row[ref] for ref, ours in names.items() if ref in row}}
        if "value_loss" in row:
            new["ppo/loss_critic"] = VALUE_LOSS_COEF * row["value_loss"]
        out.append(new)
    return out


def with_success_last_episodes(rows: list[dict[str, Any]], n: int = 100) -> list[dict[str, Any]]:
    """``rows`` with ``train/success_last100``: the success over the last ``n`` finished training episodes, the
    reference's ``avg_ep_found_goal`` (``--log-smooth-len`` 100), from ``train/success_rate`` and
    ``train/episodes``. Rows that already have it, or lack those two, are left as they are.

    >>> rows = [{"frames": 1, "train/success_rate": 0.0, "train/episodes": 80},
    ...         {"frames": 2, "train/success_rate": 1.0, "train/episodes": 60}]
    >>> [r["train/success_last100"] for r in with_success_last_episodes(rows)]   # 0/80, then 60 of the last 100
    [0.0, 0.6]
    """
    window: list[tuple[float, float]] = []  # (episodes, successes) per iteration, newest last
    out = []
    for row in rows:
        episodes, rate = row.get("train/episodes"), row.get("train/success_rate")
        if "train/success_last100" in row or episodes is None or rate is None:
            out.append(row)
            continue
        if episodes > 0 and rate == rate:  # NaN: an iteration without a finished episode adds nothing
            window.append((float(episodes), float(episodes) * float(rate)))
        total, wins = 0.0, 0.0
        for count, success in reversed(window):
            take = min(count, n - total)
            total, wins = total + take, wins + success * take / count
            if total >= n:
                break
        out.append({**row, "train/success_last100": wins / total if total else float("nan")})
    return out
