"""Training on an image/mask folder (needs the [export] extra: torch)."""
