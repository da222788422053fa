"""EDAIL on HandRotate (DRAIL easy ranges): ``python recipes/edail_handrotate.py``.

Table I / reference Hand config: discriminator 128 wide at the shallow depth (Table I "3 layers" = 1 hidden
layer computed), lr 1e-4, b = 0.4, no reward normalisation; PPO 64 wide, 5 epochs, entropy 1e-4; 5e6 frames.
At 1 % the expert set (100 pairs) is smaller than the batch (128): batches are drawn with replacement.
Needs ``src/edail_trl/assets/demos/handrotate.npz`` (or ``--demos PATH``).
"""
from edail_common import Config, DiscConfig, EDAILConfig, PPOConfig, main

CONFIG = Config(
    task="handrotate", total_frames=5_000_000, demo_fraction=0.01,
    disc=DiscConfig(hidden=128, depth=1, lr=1e-4),
    edail=EDAILConfig(bias=0.4, reward_norm=False),
    # bootstrap_truncation: the reference's time limit sits under other wrappers, so an episode's end at the
    # limit is a true terminal there (docs/concepts.md, "Deviations", row 1)
    ppo=PPOConfig(hidden=64, epochs=5, entropy_coeff=1e-4, bootstrap_truncation=False),
)

if __name__ == "__main__":
    main(CONFIG)
