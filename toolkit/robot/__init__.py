"""Robot models: loading, the bundled Fetch arm, and the CasADi transcription of Pinocchio."""

from .catalog import CATALOG
from .model import Robot

__all__ = ["CATALOG", "Robot"]
