"""The environment of the CLI processes the tests start: this checkout first on the module path,
then whatever path the test run itself has (on the GPU machine the packages live there)."""
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def child_env(**extra) -> dict:
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": path, **extra}
