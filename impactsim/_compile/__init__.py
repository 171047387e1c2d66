"""Compilation that outlives a process: XLA's options, the persistent cache, exported
programs."""
