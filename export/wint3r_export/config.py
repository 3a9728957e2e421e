"""Model dimensions: `full` (the released checkpoint) and `tiny` (same structure, small dims for tests)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Config:
    name: str
    patch_size: int
    enc_dim: int
    enc_depth: int
    enc_heads: int
    dec_dim: int
    dec_depth: int
    dec_heads: int
    state_size: int
    state_heads: int
    mlp_ratio: int
    cam_depth: int
    cam_heads: int
    cam_iters: int
    pts_proj_dim: int
    pts_upsample: tuple[int, ...]
    pts_res_blocks: int
    pts_last_conv: int
    # GroupNorm inside the residual conv blocks uses C // group_channels groups (32 upstream).
    pts_group_channels: int
    rope_freq: float = 100.0
    window_size: int = 4
    window_stride: int = 2

    @property
    def cam_dim(self) -> int:
        """Camera tokens concatenate the final and the post-global decoder token."""
        return 2 * self.dec_dim

    @property
    def state_width(self) -> int:
        """Width of the 2D position grid of the state tokens (made even, as upstream)."""
        width = int(self.state_size**0.5)
        return width + 1 if width % 2 == 1 else width

    def to_dict(self) -> dict:
        d = asdict(self)
        d["pts_upsample"] = list(self.pts_upsample)
        d["cam_dim"] = self.cam_dim
        return d


FULL = Config(
    name="full",
    patch_size=16,
    enc_dim=1024,
    enc_depth=24,
    enc_heads=16,
    dec_dim=768,
    dec_depth=12,
    dec_heads=12,
    state_size=1024,
    state_heads=16,
    mlp_ratio=4,
    cam_depth=4,
    cam_heads=16,
    cam_iters=4,
    pts_proj_dim=768,
    pts_upsample=(384, 128, 64),
    pts_res_blocks=2,
    pts_last_conv=32,
    pts_group_channels=32,
)

# Every kind of module of `full`, two layers per stack, small widths. Head dims stay multiples
# of 4 so both RoPE halves rotate in pairs, and the state branch keeps more heads than the image
# branch, as in `full`.
TINY = Config(
    name="tiny",
    patch_size=16,
    enc_dim=64,
    enc_depth=2,
    enc_heads=2,
    dec_dim=64,
    dec_depth=2,
    dec_heads=2,
    state_size=64,
    state_heads=4,
    mlp_ratio=4,
    cam_depth=2,
    cam_heads=4,
    cam_iters=4,
    pts_proj_dim=64,
    pts_upsample=(32, 16, 8),
    pts_res_blocks=2,
    pts_last_conv=8,
    pts_group_channels=8,
)

CONFIGS = {c.name: c for c in (FULL, TINY)}


def get_config(name: str) -> Config:
    try:
        return CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown config {name!r}; choose one of {sorted(CONFIGS)}") from None
