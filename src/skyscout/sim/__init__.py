"""Simulation: scenes, textures, ground truth."""
