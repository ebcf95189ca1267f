"""Foxglove views of the arm."""
