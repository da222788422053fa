"""Where the two halves of a run live, and every crossing between them.

Envs, collectors and the observation normaliser's stepping stay on the CPU (MuJoCo steps there). The learner
(discriminator, actor/critic updates, expert set, exploratory buffer, reward and return-normaliser statistics)
lives on ``--device``. Data crosses in three places, all here: a collected batch goes to the learner
(:func:`to_learner`), the collector's copy of the policy is refreshed from the learner's weights after each
update (:func:`sync_collector_policy`, as TorchRL's collectors do it), and evaluation acts with a CPU copy of the
policy (:func:`acting_policy`). On a CPU-only run each of them is the identity.
"""
from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import torch
from tensordict import TensorDictBase

from edail_trl.errors import InputError

DEVICES = ("auto", "cpu", "cuda")
CPU = torch.device("cpu")


def learner_device(name: str) -> torch.device:
    """The torch device of ``--device NAME``: ``"auto"`` is CUDA when it is available, else the CPU.

    >>> learner_device("cpu")
    device(type='cpu')
    >>> learner_device("auto") == (torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu"))
    True
    """
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("device cuda: no CUDA device is available here (torch.cuda.is_available() is False); "
                         "use --device cpu or auto (a run trained on a GPU resumes on the CPU with --device cpu)")
    if name not in DEVICES:
        raise InputError(f"device must be one of {', '.join(DEVICES)}, got {name!r}")
    return torch.device(name)


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of ``module``'s first parameter (the CPU for a module without any)."""
    return next((p.device for p in module.parameters()), CPU)


def to_learner(batch: TensorDictBase, device: torch.device) -> TensorDictBase:
    """A collected ``batch`` on the learner's ``device``: ``batch`` itself when it is already there (CPU runs)."""
    there = batch.device == device or (batch.device is None and all(
        t.device == device for t in batch.values(include_nested=True, leaves_only=True)))
    return batch if there else batch.to(device, non_blocking=True)


def collector_devices(actor: torch.nn.Module) -> dict[str, Any]:
    """Collector keywords for an ``actor`` that lives on the learner's device: none on the CPU (the collector
    acts with ``actor`` itself); otherwise env, policy and storage on the CPU, so that the collector acts with
    its own CPU copy of the policy (TorchRL casts a copy) and hands CPU batches over."""
    if module_device(actor) == CPU:
        return {}
    return {"env_device": CPU, "policy_device": CPU, "storing_device": CPU}


def sync_collector_policy(collector: Any, actor: torch.nn.Module) -> None:
    """After an update: give the collector's copy of the policy ``actor``'s new weights (a no-op where the
    collector acts with ``actor`` itself)."""
    if module_device(actor) != CPU:
        collector.update_policy_weights_()


def acting_policy(actor: torch.nn.Module) -> torch.nn.Module:
    """``actor`` for stepping CPU envs outside a collector (evaluation): ``actor`` itself on the CPU, else a
    CPU copy of it with its current weights."""
    return actor if module_device(actor) == CPU else copy.deepcopy(actor).to(CPU)


def state_tensors(state: Any, path: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """Every tensor of a (nested) state dict, with its path: what a checkpoint of ``state`` would save.

    >>> [(p, t.shape) for p, t in state_tensors({"a": torch.zeros(2), "b": [1, {"c": torch.ones(1)}]})]
    [('a', torch.Size([2])), ('b.1.c', torch.Size([1]))]
    """
    if isinstance(state, torch.Tensor):
        yield path, state
    elif isinstance(state, dict):
        for k, v in state.items():
            yield from state_tensors(v, f"{path}.{k}" if path else str(k))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            yield from state_tensors(v, f"{path}.{i}" if path else str(i))
    elif isinstance(state, TensorDictBase):
        for k, v in state.items(include_nested=True, leaves_only=True):
            yield f"{path}.{k}", v


def misplaced_tensors(objects: dict[str, Any], device: torch.device) -> list[str]:
    """The tensors of ``objects``' state dicts (each object's ``state_dict()``, or the object itself when it is
    a tensordict) that are not on ``device``, by path. Adam's ``step`` counters are exempt: PyTorch keeps them
    on the CPU by design (unless the optimiser is ``capturable``)."""
    wrong = []
    for name, obj in objects.items():
        state = obj if isinstance(obj, TensorDictBase) else obj.state_dict()
        for path, tensor in state_tensors(state, name):
            if tensor.device.type != device.type and not path.endswith(".step"):
                wrong.append(f"{path} ({tensor.device})")
    return wrong
