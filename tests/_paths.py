"""Where things are, for tests at any depth of tests/."""

from __future__ import annotations

from pathlib import Path

TESTS = Path(__file__).resolve().parent
"""The tests/ folder (its helpers, data/ and the test folders, one per layer of the package)."""
ROOT = TESTS.parent
"""The project's root (pyproject.toml, docs/, configs/)."""
DATA = TESTS / "data"
"""Real captures, byte-identical copies (tests/data/README.md)."""
