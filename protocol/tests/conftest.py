import sys
from pathlib import Path

# test helpers beside the tests (examples.py) import by name under --import-mode=importlib
sys.path.insert(0, str(Path(__file__).parent))
