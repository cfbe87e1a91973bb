"""Exploration during collection: DF-ExpEnse's candidate scoring and its baselines (E3B, Plan2Explore)."""
