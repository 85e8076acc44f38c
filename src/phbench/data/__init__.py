"""Experience storage: the uint8 sequence replay and the Lightning data module over it."""
