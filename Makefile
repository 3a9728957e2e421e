# The front door. `make demo` reconstructs the built-in sample sequence with the committed tiny
# model; `make test` runs every test (Rust and Python). Both set up what they need.

ORT_LIB := .cache/onnxruntime/libonnxruntime.so.1.31.1
export ORT_DYLIB_PATH := $(abspath $(ORT_LIB))
# With the OpenVINO execution provider, for model directories exported with --openvino.
OPENVINO_LIB := .cache/onnxruntime-openvino/onnxruntime/capi/libonnxruntime.so.1.24.1
PY := .venv/bin/python
CARGO ?= cargo

WHEELS := target/wheels

.PHONY: demo test test-rust test-rerun test-python test-wheel wheel bench-python lint fixtures check-fixtures bench ci venv ort ort-openvino \
	ffmpeg build install dist chromium docs-viewer docs-live
PREFIX ?= /usr/local

ort: $(ORT_LIB)
$(ORT_LIB):
	scripts/fetch-onnxruntime.sh

ort-openvino: $(OPENVINO_LIB)
$(OPENVINO_LIB):
	scripts/fetch-onnxruntime.sh openvino

venv:
	scripts/setup-python.sh

## ffmpeg and ffprobe, which decode video and live inputs (Debian's package).
ffmpeg:
	scripts/setup-ffmpeg.sh

## Debian's chromium, for the browser test of view.html (tests/it/viewer.rs).
chromium:
	scripts/setup-chromium.sh

## The release binary, with the ONNX Runtime library linked beside it (where the binary looks
## when neither --ort-lib nor ORT_DYLIB_PATH names one): target/release/wint3r runs as it is.
build: ort
	$(CARGO) build --release --quiet
	ln -sfn ../../$(ORT_LIB) target/release/$(notdir $(ORT_LIB))

## Reconstruct samples/scene with onnx/tiny into out/ (random weights: a structural demo).
## Without ORT_DYLIB_PATH: the binary must find its runtime by itself, as a user's would.
demo: build
	# Random tiny weights give noise depth, which the upstream edge filter removes entirely.
	env -u ORT_DYLIB_PATH target/release/wint3r reconstruct samples/scene --models onnx/tiny --out out \
		--no-edge-filter --max-points 200000

## Regenerate docs/viewer.png (the demo's view.html in headless Chromium) and docs/preview.png.
docs-viewer: build chromium
	target/release/wint3r reconstruct samples/scene --models onnx/tiny --out out/docs-viewer \
		--no-edge-filter --max-points 200000 --outputs html,preview --quiet
	scripts/chromium-headless.sh --screenshot=$(abspath docs/viewer.png) --window-size=1024,768 \
		file://$(abspath out/docs-viewer/view.html)
	cp out/docs-viewer/preview.png docs/preview.png

## Regenerate docs/live.png: `wint3r serve`'s live page mid-stream in headless Chromium, its
## fake camera playing the sample frames (taken through the DevTools protocol by
## tests/it/serve_page.rs).
docs-live: ort ffmpeg chromium
	$(CARGO) test --test it serve_page::docs_live_png -- --ignored --exact

## $(PREFIX)/lib/wint3r/ (the binary and its ONNX Runtime library side by side),
## $(PREFIX)/bin/wint3r linking to it, $(PREFIX)/share/doc/wint3r/ (README, licences).
install: build
	python3 scripts/package.py install "$(DESTDIR)$(PREFIX)"

## dist/wint3r-VERSION-x86_64-linux-gnu.tar.gz: binary, library, README and licences in one
## folder that runs from any directory.
dist: build
	python3 scripts/package.py dist dist

## target/wheels/wint3r-VERSION-cp310-abi3-*.whl: the Python package (python/), one wheel for
## every CPython from 3.10 on; it loads the onnxruntime wheel's library at run time.
wheel: venv
	rm -f $(WHEELS)/wint3r-*.whl
	cd python && ../$(PY) -m maturin build --release --quiet -o ../$(WHEELS)

## Every test: Rust (unit, orchestration, parity, CLI), Python (model, export, parity), the
## wheel's, and the Rerun feature's.
test: test-rust test-python test-wheel test-rerun

# venv: tests/it/fuse.rs bundle-adjusts its COLMAP model with the venv's pycolmap.
test-rust: ort ort-openvino ffmpeg chromium venv
	$(CARGO) test --all-targets

## The cargo feature `rerun` (recording.rrd, --rerun-connect), built only here, in a profile
## of its own (Cargo.toml: rerun-test, unoptimised): its unit tests and tests/it/rerun.rs, which
## reads the recording back with the Rerun SDK for Python (a venv of its own in
## target/rerun-venv, from PyPI, made once).
test-rerun: ort
	$(CARGO) test --profile rerun-test --features rerun --lib --test it -- rerun rrd

test-python: venv ort
	$(PY) -m pytest -q export/tests scripts/tests

## The wheel installed into an empty venv, against the release binary's files and the
## library's maps (examples/stream_maps.rs); examples/ray_batch.py on a local Ray cluster
## (Ray from PyPI into a venv of its own, once a session; pip's cache keeps the download).
test-wheel: wheel build
	$(CARGO) build --release --quiet --example stream_maps
	WINT3R_WHEEL=$$(ls $(WHEELS)/wint3r-*.whl) $(PY) -m pytest -q python/tests

## Benchmarks, not tests (not in `make test`): Python's overhead per pushed frame against the
## crate's stream (python/bench/push_overhead.py, the wheel in a venv of its own), and
## `wint3r batch` against as many `wint3r reconstruct` runs (python/bench/batch_throughput.py).
## ~10 min on 2 cores; figures in docs/python.md and docs/batch.md.
BENCH_VENV := target/bench-venv
bench-python: wheel build
	$(CARGO) build --release --quiet -p wint3r-python --example push_bench
	test -x $(BENCH_VENV)/bin/python || $(PY) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/pip install --quiet --disable-pip-version-check --force-reinstall --no-deps $(WHEELS)/wint3r-*.whl
	$(BENCH_VENV)/bin/pip install --quiet --disable-pip-version-check $(WHEELS)/wint3r-*.whl
	$(BENCH_VENV)/bin/python python/bench/push_overhead.py
	$(PY) python/bench/batch_throughput.py

lint: venv
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets -- -D warnings
	$(CARGO) clippy -p wint3r-python --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --no-deps --quiet
	.venv/bin/ruff check export scripts python examples tests
	.venv/bin/ruff format --check export scripts python examples tests

## Regenerate every committed fixture (samples, preprocess fixtures, onnx/tiny, its half-cache and
## onnx/tiny-openvino, goldens).
fixtures: venv
	$(PY) -m wint3r_export.cli fixtures

check-fixtures: venv
	$(PY) -m wint3r_export.cli fixtures --check

bench: ort
	$(CARGO) bench --bench stages

## Measure everything in docs/performance.md and rewrite the section of this CPU class and core,
## and its row of the README's Performance table (models/full and its int8 variant when models/full
## exists, else the tiny model only and no README row; for full on 2 cores ~50 min to 2.6 h,
## by core).
.PHONY: bench-report
bench-report: ort ort-openvino venv
	PYTHONPATH=scripts $(PY) -m perf_report

ci: lint test check-fixtures demo
