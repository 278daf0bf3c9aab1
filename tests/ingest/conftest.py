import sys
from pathlib import Path

# pytest runs in importlib mode: make this folder's helper modules (ingest_rows, …) importable.
sys.path.insert(0, str(Path(__file__).parent))
