"""The FLOP model (flops.py) against ONNX Runtime's profiler on the committed tiny model.

Two independent counts: the formulas from the manifest's dims, and the sum over the profiled
nodes of 2 · (their output size) · (reduction length), from the shapes the profiler records.
"""

import json

import pytest
from perf_report.common import REPO
from perf_report.flops import flops, flops_per_frame, node_flops
from perf_report.steps import profile

TINY = REPO / "onnx" / "tiny"


def profiled_flops(graph: str, h: int, w: int, pool: int) -> float:
    """Without the NCHWc layout transform: it pads conv channels to the CPU's SIMD block (8 on
    AVX2, 16 on AVX-512), so the profiled shapes would count padding, differently per CPU."""
    params = {
        "model_dir": str(TINY),
        "graph": graph,
        "pool": pool,
        "runs": 1,
        "threads": 1,
        "height": h,
        "width": w,
        "layout": False,
    }
    r = profile.work(params)
    return sum(o["gflop_per_run"] for o in r["ops"]) * 1e9


@pytest.fixture(scope="module")
def cfg() -> dict:
    if not (TINY / "manifest.json").is_file():
        pytest.fail(f"{TINY} is missing: regenerate it with `make fixtures`")
    return json.loads((TINY / "manifest.json").read_text())["config"]


# Two resolutions (4:3 and a wide one) and two pool sizes: the formulas' dependence on the
# token count and the cache length is checked, not just one value.
@pytest.mark.parametrize("h,w", [(64, 96), (128, 96)])
@pytest.mark.parametrize("graph", ["encoder", "decoder_step", "point_head"])
def test_the_formulas_match_the_profiled_nodes(cfg, graph, h, w):
    want = profiled_flops(graph, h, w, 8)
    got = flops(cfg, h, w, 8)[graph]
    assert want > 0
    # Both count the same products; they agree to rounding of the float sums.
    assert abs(got - want) <= 1e-9 * want, (
        f"{graph} at {w}×{h}: formula {got:.6e}, profiler {want:.6e}"
    )


@pytest.mark.parametrize("pool", [8, 64])
def test_the_camera_head_formula_matches_the_profiled_nodes(cfg, pool):
    want = profiled_flops("camera_head", 64, 96, pool)
    got = flops(cfg, 64, 96, pool)["camera_head"]
    assert want > 0
    assert abs(got - want) <= 1e-9 * want, (
        f"pool {pool}: formula {got:.6e}, profiler {want:.6e}"
    )


def test_the_steady_state_is_one_encoder_frame_and_half_a_window(cfg):
    f = flops(cfg, 384, 512, 8)
    want = f["encoder"] + (f["decoder_step"] + f["point_head"] + f["camera_head"]) / 2
    assert flops_per_frame(cfg, 384, 512) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize(
    "op,ins,out,want",
    [
        # [2, 3] × [3, 5]: 2 · 10 outputs · K=3
        ("MatMul", [[2, 3], [3, 5]], [[2, 5]], 60.0),
        # a pre-packed weight (shape not recorded): K from A's last dim
        ("FusedMatMul", [[4, 7], []], [[4, 6]], 2.0 * 24 * 7),
        # Gemm with B transposed ([N, K]): K is the dim that is not N
        ("Gemm", [[4, 7], [6, 7]], [[4, 6]], 2.0 * 24 * 7),
        # 3×3 conv, 2 → 4 channels, 5×5 output
        ("Conv", [[1, 2, 5, 5], [4, 2, 3, 3]], [[1, 4, 5, 5]], 2.0 * 100 * 2 * 9),
        # ConvTranspose k2 s2: one tap of every input channel per output pixel
        ("ConvTranspose", [[1, 3, 2, 2], [3, 4, 2, 2]], [[1, 4, 4, 4]], 2.0 * 64 * 3),
        # Attention Q [1, 2, 5, 8], K [1, 2, 7, 8], V [1, 2, 7, 8]: QKᵀ and AV
        (
            "Attention",
            [[1, 2, 5, 8], [1, 2, 7, 8], [1, 2, 7, 8]],
            [[1, 2, 5, 8]],
            2.0 * 10 * 7 * 16,
        ),
        # ops without FLOPs in the model, and a node without shapes
        ("Softmax", [[2, 3]], [[2, 3]], 0.0),
        ("MatMul", [[], []], [[]], 0.0),
    ],
)
def test_node_flops_by_hand(op, ins, out, want):
    assert node_flops(op, ins, out) == want
