"""Rollouts: the MLP policies, and the engine that runs many of them for full episodes at once."""
