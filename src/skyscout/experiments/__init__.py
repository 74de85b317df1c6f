"""The dissertation's experiments (§5.2): flights, their metrics and the tables beside the published values."""
