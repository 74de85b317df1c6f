"""The base of every configuration block (kept apart from config.py so block packages can import it
without importing the whole Settings tree)."""

from pydantic import BaseModel, ConfigDict


class ConfigBlock(BaseModel):
    """A frozen pydantic model that rejects unknown keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)
