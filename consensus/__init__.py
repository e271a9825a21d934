"""Distributed GP map building: KL basis of the SE kernel, per-agent GP nodes, consensus weights,
the communication graph, GP-state messages and their transports, the signal field and virtual sensor."""
