"""What every family shares: the parameters' allowed ranges and the error codes (`RESULTS`)
that a compiled program carries out and the public functions raise."""
