"""A venv of its own for a test that needs packages the project's .venv must not hold (a
second SDK, a cluster framework), made once from PyPI and kept.

    python3 scripts/test_venv.py DIR REQUIREMENT [REQUIREMENT ...]

prints DIR's interpreter. DIR is made with `python -m venv` and the requirements installed with
pip (pip's cache keeps the downloads for the next time); a stamp in DIR names the requirements
it was made with, so the same call again returns at once and a changed pin makes it anew. A lock
beside DIR lets tests that run at once share it: the second waits for the first."""

import fcntl
import shutil
import subprocess
import sys
from pathlib import Path

STAMP = ".test-venv-requirements"


def ensure(venv: Path, requirements: list[str], timeout: float = 900) -> Path:
    """DIR/bin/python with exactly `requirements` installed (made if needed)."""
    python = venv / "bin" / "python"
    want = "\n".join(requirements) + "\n"
    venv.parent.mkdir(parents=True, exist_ok=True)
    with open(venv.parent / f".{venv.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        stamp = venv / STAMP
        if python.exists() and stamp.exists() and stamp.read_text() == want:
            return python
        # A half-made or outdated venv is made anew; a folder that is no venv is left alone.
        if venv.exists() and any(venv.iterdir()) and not (venv / "pyvenv.cfg").exists():
            sys.exit(f"{venv} is not a venv: not replacing it")
        shutil.rmtree(venv, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        pip = [str(python), "-m", "pip", "--disable-pip-version-check"]
        subprocess.run(
            [*pip, "install", "--quiet", *requirements], check=True, timeout=timeout
        )
        stamp.write_text(want)
    return python


def main() -> None:
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    print(ensure(Path(sys.argv[1]).absolute(), sys.argv[2:]))


if __name__ == "__main__":
    main()
