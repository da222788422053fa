"""EDAIL on Maze2D (PointMaze Medium, DRAIL protocol): ``python recipes/edail_maze2d.py``.

Table I / reference Maze config: discriminator 128 wide (3 hidden layers computed), lr 1e-3, 5 discriminator
epochs, b = 0.4, no reward normalisation; PPO 64 wide, 5 epochs, entropy 1e-4; 1e7 frames.
"""
from edail_common import Config, DiscConfig, EDAILConfig, PPOConfig, main

CONFIG = Config(
    task="maze2d", total_frames=10_000_000, demo_fraction=0.01,
    disc=DiscConfig(hidden=128, depth=3, lr=1e-3, epochs=5),
    edail=EDAILConfig(bias=0.4, reward_norm=False),
    # bootstrap_truncation: the reference's time limit sits under other wrappers, so an episode's end at the
    # limit is a true terminal there (docs/concepts.md, "Deviations", row 1)
    ppo=PPOConfig(hidden=64, epochs=5, entropy_coeff=1e-4, bootstrap_truncation=False),
)

if __name__ == "__main__":
    main(CONFIG)
