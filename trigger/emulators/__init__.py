"""Serial emulators of the trigger generators, served on real pseudo-terminals.

They ship beside the drivers so that tests, the benchmark and ``oms trigger emulate``
exercise the drivers through real serial I/O without an instrument.
"""
