"""What every layer shares: the configuration error and the declared-settings base."""
