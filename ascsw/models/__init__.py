"""ASCNet and its baselines (needs the [export] extra: torch)."""
from ascsw.models.config import ModelConfig
from ascsw.models.registry import create_model, default_options, describe, list_models

__all__ = ["ModelConfig", "create_model", "default_options", "describe", "list_models"]
