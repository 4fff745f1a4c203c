"""Make test/ helper modules (replay_support, tracker_scenes) importable by the tests."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
