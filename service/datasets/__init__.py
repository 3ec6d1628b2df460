"""Per-dataset settings: which topics and fields hold actions and observations."""
