"""Bundled checkpoints (safetensors), found by `ascsw.checkpoint.bundled(name)`."""
