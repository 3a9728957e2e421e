"""WinT3R with the released checkpoint's module names (a flat state_dict, 1159 entries for `full`).

The four exported graphs are methods of this one module: `encode`, `decode_window` (one decoder
step), `pts_head` and `cam_head.forward_window`; `initial_state` is the constant carried into the
first window.
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import Config
from .camera_head import CameraHead
from .decoder import DecoderBlock, GlobalLocalDecoderBlock
from .encoder import EncoderBlock, LayerNorm6, PatchEmbed, grid_positions
from .point_head import PointHead
from .rope import RoPE2D


class WinT3R(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        self.cfg = cfg
        enc_rope = RoPE2D(cfg.rope_freq, fp16=True)
        dec_rope = RoPE2D(cfg.rope_freq, fp16=False)
        e, d = cfg.enc_dim, cfg.dec_dim
        self.patch_embed = PatchEmbed(cfg.patch_size, e)
        self.enc_blocks = nn.ModuleList(
            EncoderBlock(e, cfg.enc_heads, cfg.mlp_ratio, enc_rope) for _ in range(cfg.enc_depth)
        )
        self.enc_norm = LayerNorm6(e)
        self.decoder_embed = nn.Linear(e, d)
        self.cam_token = nn.Parameter(torch.zeros(1, 1, d))
        self.dec_blocks = nn.ModuleList(
            GlobalLocalDecoderBlock(d, cfg.dec_heads, cfg.mlp_ratio, dec_rope) for _ in range(cfg.dec_depth)
        )
        self.dec_norm = LayerNorm6(d)
        self.register_tokens = nn.Embedding(cfg.state_size, e)
        self.decoder_embed_state = nn.Linear(e, d)
        self.dec_blocks_state = nn.ModuleList(
            DecoderBlock(d, cfg.state_heads, cfg.mlp_ratio, dec_rope) for _ in range(cfg.dec_depth)
        )
        self.dec_norm_state = LayerNorm6(d)
        self.cam_head = CameraHead(cfg)
        self.pts_head = PointHead(cfg)
        w = cfg.state_width
        idx = torch.arange(cfg.state_size, dtype=torch.int64)
        self.register_buffer("state_pos", torch.stack((idx // w, idx % w), -1)[None], persistent=False)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """(F, 3, H, W) normalised images -> (F, H/16, W/16, enc_dim) tokens; frames independent."""
        grid = self.patch_embed(images)
        f, rows, cols, dim = grid.shape
        x = grid.reshape(f, rows * cols, dim)
        pos = grid_positions(rows, cols)
        for blk in self.enc_blocks:
            x = blk(x, pos)
        return self.enc_norm(x).reshape(f, rows, cols, dim)

    def initial_state(self) -> torch.Tensor:
        """(state_size, dec_dim): the state before the first window; independent of the images."""
        return self.decoder_embed_state(self.register_tokens.weight)

    def decode_window(self, tokens: torch.Tensor, state: torch.Tensor):
        """One decoder step over a window of S frames.

        tokens (S, rows, cols, enc_dim); state (state_size, dec_dim). Returns new_state,
        feat_final (S, rows, cols, dec_dim) (dec_norm'ed output), feat_global (same shape, the
        last layer's tokens after its global stage, not normalised) and camera (S, 2*dec_dim) =
        [final camera token, post-global camera token].
        """
        s_frames, rows, cols, _ = tokens.shape
        x = self.decoder_embed(tokens).reshape(s_frames, rows * cols, -1)
        x = torch.cat((self.cam_token.expand(s_frames, 1, x.shape[-1]), x), dim=1)
        t = x.shape[1]
        x = x.reshape(1, s_frames * t, -1)
        frame_pos = torch.cat(
            (torch.zeros(1, 1, 2, dtype=torch.int64), grid_positions(rows, cols, offset=1)), dim=1
        )
        xpos = frame_pos.expand(s_frames, t, 2).reshape(1, s_frames * t, 2)
        spos = self.state_pos
        st = state[None]
        x_global = x
        for blk_state, blk_img in zip(self.dec_blocks_state, self.dec_blocks, strict=True):
            st_next = blk_state(st, x, spos, xpos)
            x, x_global = blk_img(x, st, xpos, spos, s_frames)
            st = st_next
        new_state = self.dec_norm_state(st)[0]
        final = self.dec_norm(x).reshape(s_frames, t, -1)
        glob = x_global.reshape(s_frames, t, -1)
        camera = torch.cat((final[:, 0], glob[:, 0]), dim=-1)
        feat_final = final[:, 1:].reshape(s_frames, rows, cols, -1)
        feat_global = glob[:, 1:].reshape(s_frames, rows, cols, -1)
        return new_state, feat_final, feat_global, camera
