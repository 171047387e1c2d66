"""The tests' scipy model of an impact (`tests/reference.py`: solve_ivp with events, the
independent second integrator), for the benchmarks that compare against it."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference import impact_reference  # noqa: E402

__all__ = ["impact_reference"]
