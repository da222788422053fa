"""EDAIL on FetchPush (DRAIL protocol) from 1 % of the demonstrations: ``python recipes/edail_fetchpush.py``.

Defaults are the paper's Table I values for Push and the reference's Push config (DRAIL's `push` config): discriminator
1024 wide (Table I "5 layers" = 3 hidden layers computed), lr 1e-3, b = 0.4, batch 128, reward normalised by
the discounted-return std; PPO 256 wide, lr 1e-4 decayed linearly, 4096 frames per batch, 10 epochs,
32 minibatches, clip 0.2, entropy 1e-3, gamma 0.99, lambda 0.95; 5e6 frames.
``CONFIG`` holds those values with the reference's training loop. The command runs ``PRESET`` on top of it:
``tuned`` (8 envs x 512 steps, shared draws, >= 4 discriminator steps, the time limit bootstrapped, PPO lr 3e-5,
successes bootstrapped from max(V, 0)), because in a 5-seed screening 4 of its seeds took off by 2e6 frames and
2 of the reference loop's had not by 3e6 (docs/experiments/fetchpush-reference-loop-vs-tuned.md).
``--preset reference`` runs the reference's loop instead. Any field can be overridden:
``--seed 1 --total-frames 2e6 --logger csv --preset smoke``.
"""
from edail_common import Config, DiscConfig, EDAILConfig, PPOConfig, main

CONFIG = Config(
    task="fetchpush", total_frames=5_000_000, demo_fraction=0.01,
    disc=DiscConfig(hidden=1024, depth=3, lr=1e-3, batch_size=128, epochs=1),
    edail=EDAILConfig(bias=0.4, reward_norm=True),
    # bootstrap_truncation: the reference's time limit sits under other wrappers, so an episode's end at the
    # limit is a true terminal there (docs/concepts.md, "Deviations", row 1)
    ppo=PPOConfig(hidden=256, lr=1e-4, epochs=10, minibatches=32, entropy_coeff=1e-3, bootstrap_truncation=False),
)

PRESET = "tuned"  # what the command runs by default; another --preset replaces it

if __name__ == "__main__":
    main(CONFIG, preset=PRESET)
