"""The repository root on sys.path, so the bench/ tools import however pytest is started (they are not installed)."""
import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[2])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
