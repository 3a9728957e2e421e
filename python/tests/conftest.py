"""The wheel, built (or taken from WINT3R_WHEEL, as `make test-wheel` passes it) and installed
into an empty venv: every test runs its code in that venv's interpreter, so the package is
tested as a user gets it (numpy and onnxruntime only; no source tree on sys.path)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "onnx" / "tiny"
SCENE = ROOT / "samples" / "scene"
BINARY = ROOT / "target" / "release" / "wint3r"
STREAM_MAPS = ROOT / "target" / "release" / "examples" / "stream_maps"
ORT = ROOT / ".cache" / "onnxruntime" / "libonnxruntime.so.1.31.1"


@pytest.fixture(scope="session")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    given = os.environ.get("WINT3R_WHEEL")
    if given:
        return Path(given)
    out = tmp_path_factory.mktemp("wheels")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "maturin",
            "build",
            "--release",
            "--quiet",
            "-o",
            str(out),
        ],
        cwd=ROOT / "python",
        check=True,
    )
    (built,) = out.glob("wint3r-*.whl")
    return built


@pytest.fixture(scope="session")
def venv_python(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run(
        [
            str(python),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            str(wheel),
        ],
        check=True,
    )
    return python


# Ray for examples/ray_batch.py's test: from PyPI, kept in pip's cache after the first download.
RAY = "ray==2.60.1"


@pytest.fixture(scope="session")
def ray_python(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A venv of its own with the wheel and Ray (the wheel's venv must hold only what the
    wheel brings: test_wheel.py checks it), made once per session."""
    venv = tmp_path_factory.mktemp("ray-venv")
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run(
        [
            str(python),
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            str(wheel),
            RAY,
        ],
        check=True,
        timeout=900,
    )
    return python


class Py:
    """Runs a script in the wheel's venv, from an empty folder, without the environment's
    ORT_DYLIB_PATH (the package must find the onnxruntime wheel's library by itself)."""

    def __init__(self, python: Path, cwd: Path):
        self.python = python
        self.cwd = cwd

    def run(
        self, code: str, *args: str, timeout: float = 600
    ) -> subprocess.CompletedProcess:
        env = {
            k: v
            for k, v in os.environ.items()
            if k not in ("ORT_DYLIB_PATH", "PYTHONPATH")
        }
        env["TINY"] = str(TINY)
        env["SCENE"] = str(SCENE)
        return subprocess.run(
            [str(self.python), "-c", textwrap.dedent(code), *args],
            check=False,
            cwd=self.cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def json(self, code: str, *args: str, timeout: float = 600):
        """Runs `code`, which prints one JSON value last; returns it."""
        done = self.run(code, *args, timeout=timeout)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture
def py(venv_python: Path, tmp_path: Path) -> Py:
    return Py(venv_python, tmp_path)


@pytest.fixture(scope="session")
def binary_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`wint3r reconstruct samples/scene --models onnx/tiny`: cameras.json and depth/conf maps."""
    if not BINARY.is_file():
        pytest.fail(f"{BINARY} is missing: `make build` first")
    out = tmp_path_factory.mktemp("binary")
    env = dict(os.environ, ORT_DYLIB_PATH=str(ORT))
    subprocess.run(
        [
            str(BINARY),
            "reconstruct",
            str(SCENE),
            "--models",
            str(TINY),
            "--out",
            str(out),
            "--outputs",
            "cameras,depth,run",
            "--quiet",
        ],
        check=True,
        env=env,
        capture_output=True,
    )
    return out


@pytest.fixture(scope="session")
def library_maps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """examples/stream_maps.rs on samples/scene: every frame's world points, local points and
    confidence as the library's stream gives them."""
    if not STREAM_MAPS.is_file():
        pytest.fail(
            f"{STREAM_MAPS} is missing: `cargo build --release --example stream_maps`"
        )
    out = tmp_path_factory.mktemp("library")
    frames = sorted(str(p) for p in SCENE.glob("*.jpg"))
    env = dict(os.environ, ORT_DYLIB_PATH=str(ORT))
    subprocess.run(
        [str(STREAM_MAPS), str(TINY), str(out), *frames],
        check=True,
        env=env,
        capture_output=True,
    )
    return out
