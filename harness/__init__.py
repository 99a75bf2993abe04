"""harness: a benchmark and reproduction harness for Soft Actor-Critic, TD3 and DDPG on DeepMind Control."""
