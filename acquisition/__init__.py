"""Acquisition: camera drivers, the simulated studio, frame storage and the local-server daemon."""
