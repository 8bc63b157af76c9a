"""GenICam driver layer: one camera protocol, several backends (harvesters, Aravis, simulated)."""
