"""What an experiment sees: flights between impacts, drops and return maps, trajectories
sampled as a camera would, and the tracking of measured records."""
