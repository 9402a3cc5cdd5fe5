"""The embedded default task (`make demo`): HalfCheetah gaits and simulated users."""
