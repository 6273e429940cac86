"""Rendering on the host: plots (matplotlib) and frame files."""
