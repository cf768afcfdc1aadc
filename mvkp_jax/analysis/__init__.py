"""Analyses of trained models and their inputs."""
