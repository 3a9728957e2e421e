"""Convolutional point-map head: tokens -> local point map (camera frame) and confidence.

Two 1x1 projections (of the post-global and the final tokens) are summed, then three x2
upsampling stages, each fed a UV grid of the view plane, a bilinear resize to the image size, a
last conv pair, and the activations z = exp(.), (x, y) * z, conf = 1 + exp(.).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..config import Config


def conv3x3(cin: int, cout: int) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, padding=1, padding_mode="replicate")


class ResidualConvBlock(nn.Module):
    def __init__(self, ch: int, group_channels: int):
        super().__init__()
        self.layers = nn.Sequential(
            nn.GroupNorm(1, ch),
            nn.ReLU(),
            conv3x3(ch, ch),
            nn.GroupNorm(ch // group_channels, ch),
            nn.ReLU(),
            conv3x3(ch, ch),
        )

    def forward(self, x):
        return x + self.layers(x)


def _count(n) -> torch.Tensor:
    """n (an int or a symbolic size) as a float64 tensor of shape (1,), kept symbolic on export."""
    return torch.arange(n, dtype=torch.float64)[-1:] + 1


def linspace_centres(n, span: torch.Tensor) -> torch.Tensor:
    """n values from -span*(n-1)/n to +span*(n-1)/n, exactly as torch.linspace computes them.

    torch.linspace fills the first half as start + step*i and the second half as
    end - step*(n-1-i), each with a single rounding to float32 (computed here in float64, which
    is exact for these sizes, then rounded); its ends are rounded from float64 first.
    """
    n_f = _count(n)
    end = (span * (n_f - 1) / n_f).to(torch.float32)
    start = -end
    i = torch.arange(n, dtype=torch.float32)
    n32 = n_f.to(torch.float32)
    step = (end - start) / torch.clamp(n32 - 1, min=1)
    head = (start.double() + step.double() * i.double()).float()
    tail = (end.double() - step.double() * (n32 - 1 - i).double()).float()
    return torch.where(i < torch.floor(n32 / 2), head, tail)


def view_plane_uv(h, w, aspect: torch.Tensor) -> torch.Tensor:
    """(1, 2, h, w) grid: u along the width, v along the height, corners at +-(w, h)/diagonal."""
    norm = torch.sqrt(1 + aspect * aspect)
    u = linspace_centres(w, aspect / norm)
    v = linspace_centres(h, 1 / norm)
    uu = u[None, :].expand(h, w)
    vv = v[:, None].expand(h, w)
    return torch.stack((uu, vv), dim=0)[None]


class PointHead(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        d, g = cfg.pts_proj_dim, cfg.pts_group_channels
        self.projects = nn.ModuleList(nn.Conv2d(cfg.dec_dim, d, kernel_size=1) for _ in range(2))
        ins = [d, *cfg.pts_upsample[:-1]]
        self.upsample_blocks = nn.ModuleList(
            nn.Sequential(
                nn.Sequential(
                    nn.ConvTranspose2d(cin + 2, cout, kernel_size=2, stride=2), conv3x3(cout, cout)
                ),
                *(ResidualConvBlock(cout, g) for _ in range(cfg.pts_res_blocks)),
            )
            for cin, cout in zip(ins, cfg.pts_upsample, strict=True)
        )
        last = cfg.pts_upsample[-1]
        self.output_block = nn.ModuleList(
            [
                nn.Sequential(
                    conv3x3(last + 2, cfg.pts_last_conv), nn.ReLU(), nn.Conv2d(cfg.pts_last_conv, 4, 1)
                )
            ]
        )
        self.patch = cfg.patch_size

    @staticmethod
    def _with_uv(x, aspect):
        uv = view_plane_uv(x.shape[2], x.shape[3], aspect).expand(x.shape[0], 2, x.shape[2], x.shape[3])
        return torch.cat((x, uv), dim=1)

    def forward(self, feat_global: torch.Tensor, feat_final: torch.Tensor):
        """feat_* (F, rows, cols, dec_dim) -> points (F, H, W, 3), conf (F, H, W)."""
        rows, cols = feat_global.shape[1], feat_global.shape[2]
        img_h, img_w = rows * self.patch, cols * self.patch
        aspect = _count(cols) / _count(rows)  # = img_w / img_h
        # Contiguous NCHW, as upstream feeds the projections: the CPU conv kernel (and so the
        # summation order) depends on the memory layout.
        x = self.projects[0](feat_global.permute(0, 3, 1, 2).contiguous()) + self.projects[1](
            feat_final.permute(0, 3, 1, 2).contiguous()
        )
        for block in self.upsample_blocks:
            x = block(self._with_uv(x, aspect))
        x = F.interpolate(x, size=(img_h, img_w), mode="bilinear", align_corners=False)
        out = self.output_block[0](self._with_uv(x, aspect)).permute(0, 2, 3, 1)
        z = torch.exp(out[..., 2:3])
        points = torch.cat((out[..., 0:2] * z, z), dim=-1)
        conf = 1 + torch.exp(out[..., 3])
        return points, conf
