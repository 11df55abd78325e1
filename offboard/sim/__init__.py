"""Simulated worlds: the headless world, disturbances (wind, gusts), the named scenarios."""
