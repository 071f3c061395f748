"""The closed loop: the seeded plant, the runner that flies a controller on it, planning instances taken from it."""
