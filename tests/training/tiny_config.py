"""The smallest training run the trainer's tests share: a few updates of 16x16 maps, seconds on one core."""

from cfswarm.policy.train import TrainConfig

TINY = TrainConfig(
    total_steps=3 * 4 * 10,
    n_envs=4,
    episode_length=10,
    image_size=16,
    buffer_size=400,
    batch_size=16,
    warmup_steps=40,
    update_every=8,
    eval_every=40,
    eval_episodes=4,
    checkpoint_every=40,
)
