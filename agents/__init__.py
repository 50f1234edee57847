"""Losses, networks and update rules (RLPD, SAC, DDPG, DQN/ADQN, BC, MBRL). Filled by later issues."""
