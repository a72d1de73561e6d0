"""The plant: linear models of the process and the valves that drive it (the lowest layer)."""
