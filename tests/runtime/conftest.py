import sys
from pathlib import Path

# pytest runs in importlib mode; make the shared generators next to these tests importable.
sys.path.insert(0, str(Path(__file__).parent))
