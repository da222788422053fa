"""The recipes' config: one dataclass per component, flat names for flags, presets and saved runs."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from edail_common.config import CHOICES, FLAT_FIELDS, PRESETS, Config, parse_args
from edail_trl.errors import InputError

ROOT = Path(__file__).resolve().parents[1]


def test_flat_names_round_trip_and_are_unique() -> None:
    cfg = Config.from_flat(task="maze2d", ppo_lr=3e-5, disc_hidden=64, bootstrap_success="positive")
    assert Config.from_flat(**cfg.flat()) == cfg
    assert (cfg.ppo.lr, cfg.disc.hidden, cfg.research.bootstrap_success) == (3e-5, 64, "positive")
    assert len(FLAT_FIELDS) == len(set(FLAT_FIELDS)) == len(cfg.flat())


def test_every_preset_key_is_a_flat_name() -> None:
    for name, overrides in PRESETS.items():
        assert set(overrides) <= set(FLAT_FIELDS), name


def test_unknown_field_is_refused_with_its_name() -> None:
    with pytest.raises(InputError, match="unknown config field.*ppo_learning_rate"):
        Config.from_flat(ppo_learning_rate=1e-3)
    with pytest.raises(InputError, match="unknown config field.*nope"):
        Config().replace(nope=1)


def test_choices_are_checked_also_without_the_command_line() -> None:
    assert CHOICES["explore_gate"] == ("reference", "batch")
    with pytest.raises(InputError, match="explore_gate must be one of reference, batch; got 'sometimes'"):
        Config.from_flat(explore_gate="sometimes")


def test_every_field_is_a_flag_with_its_flat_name() -> None:
    argv, expected = [], {}
    for name, value in Config().flat().items():
        new = {bool: lambda v: not v, int: lambda v: v + 2, float: lambda v: v / 2 if v else 0.5}.get(type(value))
        if new is None or name in ("collector_workers", "num_envs", "frames_per_batch", "bootstrap_success"):
            continue  # strings, options and fields whose valid values depend on each other
        expected[name] = new(value)
        text = str(expected[name]).lower() if isinstance(value, bool) else str(expected[name])
        argv += ["--" + name.replace("_", "-"), text]
    cfg = parse_args(Config(), [a for a in argv if a not in ("--demo-fraction", str(expected["demo_fraction"]))]
                     + ["--demo-fraction", "0.5"])
    expected["demo_fraction"] = 0.5
    for name, value in expected.items():
        assert cfg.flat()[name] == pytest.approx(value), name


def test_flags_parse_as_before(capsys: pytest.CaptureFixture[str]) -> None:
    cfg = parse_args(Config(), ["--total-frames", "2e6", "--progress", "false", "--reward-norm=no",
                                "--bootstrap-success", "positive", "--preset", "smoke", "--ppo-lr", "1e-3"])
    assert (cfg.total_frames, cfg.run.progress, cfg.edail.reward_norm) == (2_000_000, False, False)
    assert (cfg.research.bootstrap_success, cfg.preset, cfg.ppo.lr) == ("positive", "smoke", 1e-3)
    assert cfg.disc.hidden == PRESETS["smoke"]["disc_hidden"]  # the preset under the flags
    assert parse_args(Config(), ["--preset", "smoke", "--disc-hidden", "8"]).disc.hidden == 8


def test_help_lists_the_flags_by_component(capsys: pytest.CaptureFixture[str], monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit) as exit_info:
        parse_args(Config(), ["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for group in ("env", "disc", "edail", "ppo", "bc", "run", "research"):
        assert f"{group} options" in out, group
    assert out.index("research options") < out.index("--explore-gate") and "--ppo-lr FLOAT" in out


def test_a_config_saved_with_a_retired_field_loads() -> None:
    """``exploratory`` was a field until it became the method's own (``Config.exploratory``): the committed runs'
    config.json files and checkpoints hold it, and they load as they ran."""
    saved = json.loads((ROOT / "docs/results/screening/edail_fetchpush_0.01_s0_reference_5e6/config.json").read_text())
    assert saved["exploratory"] is True
    cfg = Config.from_saved(saved)
    assert cfg.exploratory and cfg.name == "edail_fetchpush_0.01_s0_reference_5e6"
    with pytest.raises(InputError, match="unknown config field"):
        Config.from_flat(exploratory=False)  # not a setting any more
