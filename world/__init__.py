"""The world: physics, sensing, scenarios, metrics, the in-process engine and the world process."""
