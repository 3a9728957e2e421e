"""The int8 recipe for this CPU: every quantization scheme per stage (`wint3r_export.quant_study`),
the recipe its rule keeps, whole sequences through that recipe, through the earlier per-tensor
int8 and through the ladder towards fp32 that `accurate` picks from, and the attention products
in int8 (which no recipe quantizes), measured.

Runs before the bench: the int8 directory the later steps measure is the recipe chosen here
(`__main__` writes it when it is missing)."""

from __future__ import annotations

from ..common import WORK, log, quiet, worker

# The quantized graphs of every scheme, kept between runs (a few minutes to write for `full`).
GRAPHS = WORK / "quant-graphs"


def measure(args, dirs, res):
    quiet(args, heavy=True)
    params = {
        "models": str(dirs["fp32"]),
        "work": str(GRAPHS),
        "threads": args.threads,
        "rounds": args.quant_rounds,
    }
    return worker("quant", params, 6 * 3600)


def work(p: dict) -> dict:
    import json
    from pathlib import Path

    from wint3r_export import quant_study
    from wint3r_export.quantize import RECIPES

    models, work_dir = Path(p["models"]), Path(p["work"])
    out = quant_study.study(models, work_dir, p["threads"], p["rounds"], log=log)
    out["chosen"] = quant_study.choose(out)
    out["ladder"] = quant_study.ladder(out, out["chosen"])
    out["end_to_end"] = quant_study.end_to_end(
        models,
        {"int8": RECIPES["int8"], **out["ladder"]},
        work_dir,
        p["threads"],
        log=log,
    )
    out["accurate"] = quant_study.accurate(out)
    manifest = json.loads((models / "manifest.json").read_text())
    out["attention"] = quant_study.attention(manifest, p["threads"], log=log)
    return out
