"""The task catalogue: one JSON file per environment family (installed as ``latent_envs.tasks``)."""
