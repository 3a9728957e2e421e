"""The `full` model has exactly the released checkpoint's state_dict (wint3r.md §2.3)."""

import re
from collections import Counter
from pathlib import Path

from wint3r_export.config import FULL, TINY
from wint3r_export.model import WinT3R

TABLE = Path(__file__).parent / "data" / "checkpoint_keys.tsv"

# Entries and parameters per top-level prefix, from the checkpoint's module tree.
PREFIXES = {
    "patch_embed": (2, 787_456),
    "enc_blocks": (288, 302_309_376),
    "enc_norm": (2, 2_048),
    "decoder_embed": (2, 787_200),
    "cam_token": (1, 768),
    "dec_blocks": (432, 198_494_208),
    "dec_norm": (2, 1_536),
    "register_tokens": (1, 1_048_576),
    "decoder_embed_state": (2, 787_200),
    "dec_blocks_state": (288, 113_439_744),
    "dec_norm_state": (2, 1_536),
    "cam_head": (69, 121_625_102),
    "pts_head": (68, 10_179_172),
}


def read_table():
    rows = [line.split("\t") for line in TABLE.read_text().splitlines() if not line.startswith("#")]
    return {k: tuple(int(x) for x in s.split("x")) for k, s in rows}


def test_full_state_dict_matches_the_checkpoint_table():
    sd = WinT3R(FULL).state_dict()
    got = {k: tuple(v.shape) for k, v in sd.items()}
    want = read_table()
    assert sorted(got.keys() - want.keys()) == []
    assert sorted(want.keys() - got.keys()) == []
    assert {k: v for k, v in got.items() if want[k] != v} == {}
    assert len(sd) == 1159
    assert sum(v.numel() for v in sd.values()) == 749_463_922


def test_per_prefix_counts():
    sd = WinT3R(FULL).state_dict()
    entries, params = Counter(), Counter()
    for k, v in sd.items():
        p = k.split(".")[0]
        entries[p] += 1
        params[p] += v.numel()
    assert {p: (entries[p], params[p]) for p in entries} == PREFIXES


def test_shapes_named_in_the_spec():
    t = read_table()
    assert t["patch_embed.proj.weight"] == (1024, 3, 16, 16)
    assert t["enc_blocks.0.attn.qkv.weight"] == (3072, 1024)
    assert t["dec_blocks.0.cross_attn.projq.weight"] == (768, 768)
    assert t["dec_blocks_state.11.mlp.fc1.weight"] == (3072, 768)
    assert t["cam_head.trunk.3.attn.qkv.weight"] == (4608, 1536)
    assert t["cam_head.poseLN_modulation.1.weight"] == (4608, 1536)
    assert t["cam_head.empty_pose_tokens"] == (1, 1, 7)
    assert t["pts_head.upsample_blocks.1.0.0.weight"] == (386, 128, 2, 2)
    assert t["pts_head.upsample_blocks.2.2.layers.5.weight"] == (64, 64, 3, 3)
    assert t["pts_head.output_block.0.0.weight"] == (32, 66, 3, 3)
    assert t["register_tokens.weight"] == (1024, 1024)


def test_tiny_has_every_kind_of_module():
    """Same key patterns as full once block indices are dropped (2 layers per stack)."""

    def patterns(cfg):
        return {".".join(p for p in k.split(".") if not p.isdigit()) for k in WinT3R(cfg).state_dict()}

    assert patterns(TINY) == patterns(FULL)
    # wint3r.md §8: 125 distinct key patterns once block indices are replaced.
    assert len({re.sub(r"\.\d+\.", ".N.", k) for k in WinT3R(FULL).state_dict()}) == 125
    total = sum(v.numel() for v in WinT3R(TINY).state_dict().values())
    assert total * 4 < 5 * 2**20
