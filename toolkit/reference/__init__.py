"""Ground-truth solutions of a problem (direct transcription + Ipopt)."""

from .ipopt import solve_ipopt, transcribe

__all__ = ["solve_ipopt", "transcribe"]
