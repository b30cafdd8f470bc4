"""Perception study: datasets, training, shipped front-ends."""
