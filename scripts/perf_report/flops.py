"""The FLOP model: FLOPs per stage from the manifest's dims, and per profiled node from its shapes.

2 flops per multiply-add; linear layers, attention QKᵀ and AV, convolutions (incl. transposed).
Norms, softmax, activations, RoPE, resizes, casts and residual adds are not counted. The two
counts are independent (one from the config, one from the shapes ONNX Runtime's profiler
records), and scripts/tests/test_flops.py holds them against each other on onnx/tiny.
"""

from __future__ import annotations

import math


def flop_terms(
    cfg: dict, h: int, w: int, pool: int = 8
) -> dict[str, list[tuple[str, str, float]]]:
    """Per stage: [(term, formula, flops)]; decoder, point head and camera head per window."""
    p = cfg["patch_size"]
    rows, cols = h // p, w // p
    P = rows * cols
    E, Le, r = cfg["enc_dim"], cfg["enc_depth"], cfg["mlp_ratio"]
    D, Ld, S = cfg["dec_dim"], cfg["dec_depth"], cfg["state_size"]
    win = cfg["window_size"]
    T = win * (1 + P)
    C, I, Lc = cfg["cam_dim"], cfg["cam_iters"], cfg["cam_depth"]
    n = win
    Cp, up, R, Cl = (
        cfg["pts_proj_dim"],
        cfg["pts_upsample"],
        cfg["pts_res_blocks"],
        cfg["pts_last_conv"],
    )
    F = win
    enc = [
        ("patch embedding (p×p conv, 3→E)", "2·P·3p²·E", 2 * P * 3 * p * p * E),
        ("qkv + output projections", "L_e·2·P·E·4E", Le * 2 * P * E * 4 * E),
        ("attention QKᵀ + AV", "L_e·4·P²·E", Le * 4 * P * P * E),
        ("MLP", "L_e·2·2·P·E·rE", Le * 4 * P * E * r * E),
    ]
    dec = [
        ("decoder_embed (E→D, 4P tokens)", "2·4P·E·D", 2 * win * P * E * D),
        (
            "image: cross-attn projections (q, out on T; k, v on S)",
            "L_d·(4·T·D² + 4·S·D²)",
            Ld * (4 * T * D * D + 4 * S * D * D),
        ),
        ("image: cross-attn QKᵀ + AV (T × S)", "L_d·4·T·S·D", Ld * 4 * T * S * D),
        ("image: global self-attn projections", "L_d·8·T·D²", Ld * 8 * T * D * D),
        ("image: global self-attn QKᵀ + AV (T × T)", "L_d·4·T²·D", Ld * 4 * T * T * D),
        ("image: MLP", "L_d·4r·T·D²", Ld * 4 * r * T * D * D),
        ("image: local self-attn projections", "L_d·8·T·D²", Ld * 8 * T * D * D),
        (
            "image: local self-attn QKᵀ + AV (4 × (1+P)²)",
            "L_d·4·4·(1+P)²·D",
            Ld * 16 * (1 + P) ** 2 * D,
        ),
        ("image: MLP1", "L_d·4r·T·D²", Ld * 4 * r * T * D * D),
        ("state: self-attn projections", "L_d·8·S·D²", Ld * 8 * S * D * D),
        ("state: self-attn QKᵀ + AV (S × S)", "L_d·4·S²·D", Ld * 4 * S * S * D),
        (
            "state: cross-attn projections (q, out on S; k, v on T)",
            "L_d·(4·S·D² + 4·T·D²)",
            Ld * (4 * S * D * D + 4 * T * D * D),
        ),
        ("state: cross-attn QKᵀ + AV (S × T)", "L_d·4·S·T·D", Ld * 4 * S * T * D),
        ("state: MLP", "L_d·4r·S·D²", Ld * 4 * r * S * D * D),
    ]
    cam = [
        (
            # The first iteration modulates by the learned empty pose: a constant, folded
            # out of the graph at export, so I − 1 iterations compute it.
            "pose embedding + AdaLN modulation (iterations 2…I)",
            "(I−1)·(2·n·7·C + 2·n·C·3C)",
            (I - 1) * (2 * n * 7 * C + 2 * n * C * 3 * C),
        ),
        ("trunk qkv + output projections", "I·L_c·8·n·C²", I * Lc * 8 * n * C * C),
        (
            "trunk attention QKᵀ + AV (n × (pool+n))",
            "I·L_c·4·n·(pool+n)·C",
            I * Lc * 4 * n * (pool + n) * C,
        ),
        ("trunk MLP", "I·L_c·4r·n·C²", I * Lc * 4 * r * n * C * C),
        (
            "pose MLP (C→C/2→7)",
            "I·(2·n·C·C/2 + 2·n·C/2·7)",
            I * (n * C * C + n * C * 7),
        ),
    ]
    pts = [("1×1 projections ×2 (D→Cp)", "F·2·2·P·D·Cp", F * 4 * P * D * Cp)]
    cin = Cp
    for k, cout in enumerate(up, start=1):
        nk = (rows << k) * (cols << k)
        pts += [
            (
                f"stage {k}: ConvTranspose k2 s2 ({cin}+2→{cout}, {rows << k}×{cols << k})",
                f"F·2·n_{k}·(c_in+2)·c_{k}",
                F * 2 * nk * (cin + 2) * cout,
            ),
            (
                f"stage {k}: 3×3 conv ({cout}→{cout})",
                f"F·2·n_{k}·9·c_{k}²",
                F * 2 * nk * 9 * cout * cout,
            ),
            (
                f"stage {k}: {R} residual blocks × two 3×3 convs",
                f"F·R·2·2·n_{k}·9·c_{k}²",
                F * R * 4 * nk * 9 * cout * cout,
            ),
        ]
        cin = cout
    pts += [
        (
            f"output 3×3 conv ({cin}+2→{Cl}, {h}×{w})",
            "F·2·H·W·9·(c_3+2)·C_l",
            F * 2 * h * w * 9 * (cin + 2) * Cl,
        ),
        (f"output 1×1 conv ({Cl}→4)", "F·2·H·W·C_l·4", F * 2 * h * w * Cl * 4),
    ]
    return {"encoder": enc, "decoder_step": dec, "point_head": pts, "camera_head": cam}


def flops(cfg: dict, h: int, w: int, pool: int = 8) -> dict[str, float]:
    return {
        k: float(sum(t[2] for t in v)) for k, v in flop_terms(cfg, h, w, pool).items()
    }


def flops_per_frame(cfg: dict, h: int, w: int) -> float:
    """Steady state: one frame encoded once, half a window of everything else (stride 2)."""
    f = flops(cfg, h, w, 8)
    per_window = cfg["window_size"] // cfg["window_stride"]
    return (
        f["encoder"]
        + (f["decoder_step"] + f["point_head"] + f["camera_head"]) / per_window
    )


# ----------------------------------------------------------------------------------------------
# Workers (each in its own process)
# ----------------------------------------------------------------------------------------------


MATMUL_OPS = (
    "MatMul",
    "FusedMatMul",
    "MatMulInteger",
    "DynamicQuantizeMatMul",
    "MatMulIntegerToFloat",
    "Gemm",
    "QGemm",
)
CONV_OPS = ("Conv", "FusedConv", "NhwcConv", "ConvInteger")


def node_flops(op: str, ins: list, out: list) -> float:
    """FLOPs of one profiled node from the shapes the profiler records.

    The profiler leaves out weights that ONNX Runtime pre-packed (their shape is missing or
    empty), so: a matmul's K comes from B when B is recorded, else from A's last dim (A not
    transposed, as the exporter writes linear layers); a conv needs its weight; a
    ConvTranspose is counted as kernel = stride (each output pixel gets one tap of every input
    channel: 2 · outputs · C_in), which is the point head's k2 s2.
    """
    try:
        y = out[0]
        if not y:
            return 0.0
        if op in MATMUL_OPS:
            a = ins[0] if ins else []
            b = ins[1] if len(ins) > 1 else []
            if len(b) >= 2:
                k = b[-2] if b[-1] == y[-1] else b[-1]
            elif a:
                k = a[-1]
            else:
                return 0.0
            return 2.0 * math.prod(y) * k
        if op in CONV_OPS:
            wt = ins[1] if len(ins) > 1 else []
            if len(wt) == 6:  # NCHWc-blocked weight [Co/b, Ci/b, kh, kw, b, b]
                return 2.0 * math.prod(y) * wt[1] * wt[5] * wt[2] * wt[3]
            if len(wt) >= 3:
                return 2.0 * math.prod(y) * math.prod(wt[1:])
            return 0.0
        if op == "ConvTranspose":
            return 2.0 * math.prod(y) * ins[0][1]
        if op in ("Attention", "MultiHeadAttention"):
            # QKᵀ and AV; Q [B, H, Sq, D] or [B, Sq, H·D], K [.., Skv, ..], V likewise.
            q, k, v = ins[0], ins[1], ins[2]
            return 2.0 * math.prod(q[:-1]) * k[-2] * (q[-1] + v[-1])
    except (IndexError, TypeError):
        return 0.0
    return 0.0
