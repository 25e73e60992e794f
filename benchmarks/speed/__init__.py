"""Speed: neighbour search, solver throughput and memory, the SPlisHSPlasH race, the surrogate, the GPU check."""
