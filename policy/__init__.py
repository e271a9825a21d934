"""The policy: the paper's environment, observations, networks, exported-policy runtime, baselines,
MADDPG training, export and evaluation."""
