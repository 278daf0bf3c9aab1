import sys
from pathlib import Path

# importlib mode does not put test folders on sys.path; the scene helpers live next to the tests.
sys.path.insert(0, str(Path(__file__).parent))
