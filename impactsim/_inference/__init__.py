"""From data to parameters: fits of return maps and trajectories, fit files, and
sensitivities."""
