import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# The report package (scripts/perf_report) and the export pipeline of this checkout.
sys.path.insert(0, str(REPO / "scripts"))
sys.path.insert(0, str(REPO / "export"))
