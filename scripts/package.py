"""Installs or packs a wint3r binary with the ONNX Runtime library it loads, and the licences.

    python3 scripts/package.py install PREFIX [--binary PATH]
        PREFIX/lib/wint3r/: wint3r and libonnxruntime.so.VERSION side by side;
        PREFIX/bin/wint3r: a symlink to it; PREFIX/share/doc/wint3r/: README.md, licenses/.
    python3 scripts/package.py dist OUTDIR [--binary PATH]
        OUTDIR/wint3r-VERSION-x86_64-linux-gnu.tar.gz: one folder holding wint3r, the library
        beside it, README.md and licenses/. It runs from any directory, with nothing to set.

The binary looks for a libonnxruntime.so* next to itself (its real file: a symlink to it is
followed) when neither --ort-lib nor ORT_DYLIB_PATH names one. The library and its licence come
from scripts/fetch-onnxruntime.sh (the pinned PyPI wheel). `make install` and `make dist` run
this on the release build; the tests run it on theirs (`--binary`).
"""

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tarfile
import tempfile
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# Files that carry a crate's licence terms, by name prefix (upper case).
LICENCE_PREFIXES = ("LICENSE", "LICENCE", "COPYING", "COPYRIGHT", "NOTICE", "UNLICENSE")


def run(cmd: list[str], **kw) -> str:
    """Runs a command and returns its stdout; a missing program is named with its package."""
    try:
        return subprocess.run(
            cmd, check=True, capture_output=True, text=True, **kw
        ).stdout
    except FileNotFoundError:
        hint = {"cargo": "https://rustup.rs", "rustc": "https://rustup.rs"}.get(
            cmd[0], ""
        )
        sys.exit(f"error: `{cmd[0]}` is not installed {hint}".rstrip())
    except subprocess.CalledProcessError as e:
        sys.exit(f"error: {' '.join(cmd)} failed:\n{e.stderr}")


def crate_version() -> str:
    with open(REPO / "Cargo.toml", "rb") as f:
        return tomllib.load(f)["package"]["version"]


def onnxruntime() -> tuple[Path, list[Path]]:
    """The library, fetched if needed, and its licence files."""
    out = run([str(REPO / "scripts/fetch-onnxruntime.sh")], cwd=REPO)
    lib = REPO / out.strip().splitlines()[-1]
    licences = [lib.parent / "LICENSE", lib.parent / "ThirdPartyNotices.txt"]
    for f in [lib, *licences]:
        if not f.is_file():
            sys.exit(f"error: {f} is missing after scripts/fetch-onnxruntime.sh")
    return lib, licences


def rust_crates() -> list[dict]:
    """The crates compiled into the binary: the normal dependencies of wint3r, transitively."""
    host = next(
        line.split(": ", 1)[1]
        for line in run(["rustc", "-vV"]).splitlines()
        if line.startswith("host: ")
    )
    meta = json.loads(
        run(
            [
                "cargo",
                "metadata",
                "--format-version",
                "1",
                "--locked",
                "--filter-platform",
                host,
            ],
            cwd=REPO,
        )
    )
    packages = {p["id"]: p for p in meta["packages"]}
    nodes = {n["id"]: n for n in meta["resolve"]["nodes"]}
    root = meta["resolve"]["root"]
    seen, todo = set(), [root]
    while todo:
        node = nodes[todo.pop()]
        for dep in node["deps"]:
            normal = any(k["kind"] is None for k in dep["dep_kinds"])
            if normal and dep["pkg"] not in seen:
                seen.add(dep["pkg"])
                todo.append(dep["pkg"])
    return sorted((packages[i] for i in seen), key=lambda p: (p["name"], p["version"]))


def write_licences(dest: Path, ort_licences: list[Path]) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("LICENSE-MIT", "LICENSE-APACHE"):  # wint3r's own, MIT OR Apache-2.0
        shutil.copy2(REPO / name, dest / name)
    # The eval plots' font is compiled into the binary; its licence (SIL OFL 1.1) goes with it.
    (dest / "fonts").mkdir(parents=True)
    shutil.copy2(REPO / "assets/fonts/LICENSE-Liberation.txt", dest / "fonts")
    (dest / "onnxruntime").mkdir(parents=True)
    for f in ort_licences:
        shutil.copy2(f, dest / "onnxruntime" / f.name)
    rows = []
    for p in rust_crates():
        src = Path(p["manifest_path"]).parent
        files = sorted(
            f
            for f in src.iterdir()
            if f.is_file() and f.name.upper().startswith(LICENCE_PREFIXES)
        )
        folder = dest / "rust" / f"{p['name']}-{p['version']}"
        folder.mkdir(parents=True)
        for f in files:
            shutil.copy2(f, folder / f.name)
        names = ", ".join(f.name for f in files) or "none shipped with the crate"
        rows.append(
            f"| {p['name']} | {p['version']} | {p['license'] or '?'} | {names} |"
        )
    (dest / "rust-crates.md").write_text(
        "# Rust crates compiled into wint3r\n\n"
        "Each crate's licence files, as published on crates.io, are in rust/NAME-VERSION/.\n\n"
        "| crate | version | licence | files |\n| --- | --- | --- | --- |\n"
        + "\n".join(rows)
        + "\n"
    )


def readme(version: str, lib: Path) -> str:
    ort = lib.name.removeprefix("libonnxruntime.so.")
    try:
        built_on = platform.freedesktop_os_release().get("PRETTY_NAME", "Linux")
    except OSError:
        built_on = "Linux"
    return f"""# wint3r {version}

Streaming WinT3R 3D reconstruction (camera poses and dense point maps from a stream of images)
on CPU ONNX Runtime.

- `wint3r`: the program.
- `{lib.name}`: ONNX Runtime {ort} (from the `onnxruntime` wheel on PyPI). `wint3r` loads it
  from beside itself; `--ort-lib PATH` or `ORT_DYLIB_PATH` choose another one.
- `licenses/`: ONNX Runtime's licence and third-party notices, and the licence files of every
  Rust crate compiled into `wint3r` (`licenses/rust-crates.md` lists them).

Run it from any directory:

```sh
wint3r --version                       # this version, and the runtime it loads and from where
wint3r info --models MODEL_DIR         # a model directory's contract and graphs
wint3r reconstruct frames/ --models MODEL_DIR --out out/
```

A model directory (`manifest.json` and four ONNX graphs) comes from the project's export
pipeline; none is included. The released WinT3R weights are licensed for non-commercial use
only.

Needs x86_64 Linux with the C library of the system it was built on ({built_on}) or newer,
and libstdc++ (every Debian system has it).

wint3r itself is licensed MIT OR Apache-2.0.
"""


def stage(
    root: Path, binary: Path, lib: Path, licences: list[Path], version: str
) -> None:
    """Puts the binary and the library side by side in `root`, with the README and licences."""
    root.mkdir(parents=True)
    shutil.copy2(binary, root / "wint3r")
    shutil.copy2(lib, root / lib.name)
    (root / "README.md").write_text(readme(version, lib))
    write_licences(root / "licenses", licences)


def install(prefix: Path, binary: Path) -> None:
    lib, licences = onnxruntime()
    version = crate_version()
    with tempfile.TemporaryDirectory() as tmp:
        staged = Path(tmp) / "wint3r"
        stage(staged, binary, lib, licences, version)
        home, doc, bin_dir = (
            prefix / "lib/wint3r",
            prefix / "share/doc/wint3r",
            prefix / "bin",
        )
        for d in (home, doc, bin_dir):
            d.mkdir(parents=True, exist_ok=True)
        for name in ("wint3r", lib.name):
            shutil.copy2(staged / name, home / name)
        shutil.copy2(staged / "README.md", doc / "README.md")
        shutil.rmtree(doc / "licenses", ignore_errors=True)
        shutil.copytree(staged / "licenses", doc / "licenses")
        link = bin_dir / "wint3r"
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(os.path.relpath(home / "wint3r", bin_dir))
    print(link)


def dist(outdir: Path, binary: Path) -> None:
    lib, licences = onnxruntime()
    version = crate_version()
    name = f"wint3r-{version}-{platform.machine()}-linux-gnu"
    outdir.mkdir(parents=True, exist_ok=True)
    tarball = outdir / f"{name}.tar.gz"
    with tempfile.TemporaryDirectory(dir=outdir) as tmp:
        stage(Path(tmp) / name, binary, lib, licences, version)

        def owned_by_nobody(info: tarfile.TarInfo) -> tarfile.TarInfo:
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            return info

        partial = Path(tmp) / "partial.tar.gz"
        with tarfile.open(partial, "w:gz") as tar:
            tar.add(Path(tmp) / name, arcname=name, filter=owned_by_nobody)
        # Atomic: a reader never sees half a tarball.
        os.replace(partial, tarball)
    print(tarball)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["install", "dist"])
    ap.add_argument("dest", type=Path, help="PREFIX for install, OUTDIR for dist")
    ap.add_argument("--binary", type=Path, default=REPO / "target/release/wint3r")
    args = ap.parse_args()
    if not args.binary.is_file():
        sys.exit(
            f"error: {args.binary} does not exist: run `cargo build --release` first"
        )
    if args.action == "install":
        install(args.dest.resolve(), args.binary.resolve())
    else:
        dist(args.dest.resolve(), args.binary.resolve())


if __name__ == "__main__":
    main()
