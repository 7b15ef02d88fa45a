"""Timing scripts; not part of any pipeline run."""
