import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bindings" / "python"))
os.environ.setdefault("RENDERLOC_LIB", str(ROOT / "target" / "release" / "librenderloc.so"))
SHARED = Path(os.environ.get("RENDERLOC_SHARED", ROOT.parent / "shared"))
