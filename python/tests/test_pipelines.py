"""wint3r.reconstruct and wint3r.eval from the installed wheel: the CLI's pipelines, their
summaries as dicts, options as the CLI's flags, progress, errors, Ctrl-C."""

import json

import numpy as np
from conftest import SCENE


def test_reconstruct_writes_the_clis_files_and_returns_run_json(
    py, binary_run, tmp_path
):
    out = tmp_path / "run"
    got = py.json(
        """
import json, os, sys, wint3r
calls = []
summary = wint3r.reconstruct(os.environ["SCENE"], sys.argv[1], models=os.environ["TINY"],
                             outputs=["cameras", "depth", "run"], progress=lambda *a: calls.append(a))
print(json.dumps([summary, [c[:2] for c in calls]]))
""",
        str(out),
    )
    summary, calls = got
    assert summary == json.loads((out / "run.json").read_text())
    assert summary["frames"] == 8 and summary["complete"] is True
    assert calls == [[i, 8] for i in range(1, 9)]
    mine = json.loads((out / "cameras.json").read_text())["frames"]
    theirs = json.loads((binary_run / "cameras.json").read_text())["frames"]
    assert [f["c2w"] for f in mine] == [f["c2w"] for f in theirs]
    for i in range(8):
        a = np.load(out / "depth" / f"{i:06d}.npy")
        assert np.array_equal(a, np.load(binary_run / "depth" / f"{i:06d}.npy"))


def test_reconstruct_options_are_the_clis_flags(py, tmp_path):
    got = py.json(
        """
import json, os, sys, wint3r
out = []
s = wint3r.reconstruct(os.environ["SCENE"], sys.argv[1], models=os.environ["TINY"],
                       outputs="tum,run", every=2, size=256, no_edge_filter=True)
out.append([s["frames"], s["long_edge"], sorted(os.listdir(sys.argv[1]))])
for bad in (dict(no_such_flag=1), dict(every="x"), dict(size=100)):
    try:
        wint3r.reconstruct(os.environ["SCENE"], sys.argv[1] + "-bad", models=os.environ["TINY"], **bad)
        out.append(None)
    except wint3r.InputError as e:
        out.append(str(e).splitlines()[0])
print(json.dumps(out))
""",
        str(tmp_path / "run"),
    )
    assert got[0] == [4, 256, ["run.json", "trajectory.tum"]]
    assert "--no-such-flag" in got[1]
    assert "'x'" in got[2] and "--every" in got[2]
    assert "long edge 100 px" in got[3]


def test_reconstruct_errors_are_exceptions_with_the_clis_message(py, tmp_path):
    got = py.json(
        """
import json, os, sys, wint3r
out = []
for inp, models in ((sys.argv[1], os.environ["TINY"]), (os.environ["SCENE"], sys.argv[1])):
    try:
        wint3r.reconstruct(inp, sys.argv[2], models=models)
        out.append(None)
    except wint3r.Error as e:
        out.append([type(e).__name__, str(e)])
print(json.dumps(out))
""",
        str(tmp_path / "nothing-here"),
        str(tmp_path / "out"),
    )
    assert got[0] is not None and got[0][0] in ("InputError", "IoError")
    assert "nothing-here" in got[0][1]
    assert got[1] is not None and got[1][0] in ("ModelError", "IoError")
    assert "nothing-here" in got[1][1]


def test_ctrl_c_stops_reconstruct_with_the_finished_frames_written(py, tmp_path):
    out = tmp_path / "run"
    got = py.json(
        """
import json, os, signal, sys, wint3r
# Python's own handler, whatever this process inherited (a background job ignores SIGINT).
signal.signal(signal.SIGINT, signal.default_int_handler)
def progress(done, total, seconds):
    if done == 3:
        os.kill(os.getpid(), signal.SIGINT)
try:
    wint3r.reconstruct(os.environ["SCENE"], sys.argv[1], models=os.environ["TINY"],
                       outputs="cameras,run", progress=progress)
    print(json.dumps("finished"))
except KeyboardInterrupt:
    print(json.dumps("interrupted"))
""",
        str(out),
    )
    assert got == "interrupted"
    run = json.loads((out / "run.json").read_text())
    cams = json.loads((out / "cameras.json").read_text())["frames"]
    assert run["complete"] is False and 3 <= run["frames"] < 8
    assert [c["index"] for c in cams] == list(range(run["frames"]))


def test_eval_returns_the_report(py, tmp_path):
    out = tmp_path / "run"
    got = py.json(
        """
import json, os, sys, wint3r
wint3r.reconstruct(os.environ["SCENE"], sys.argv[1], models=os.environ["TINY"], outputs="tum,cameras,run")
gt = os.path.join(sys.argv[1], "trajectory.tum")
report = wint3r.eval(sys.argv[1], gt, out=sys.argv[2])
try:
    wint3r.eval(sys.argv[1], gt + ".missing")
except wint3r.Error as e:
    report["error"] = [type(e).__name__, str(e)]
print(json.dumps(report))
""",
        str(out),
        str(tmp_path / "eval.json"),
    )
    assert got["frames"]["matched"] == 8
    assert got["trajectory"]["sim3"]["ate"]["rmse"] < 1e-6
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written["trajectory"] == got["trajectory"]
    assert "trajectory.tum.missing" in got["error"][1]


def test_a_manifest_entry_runs_on_the_open_model(py, tmp_path):
    """read_manifest reads `wint3r batch`'s manifest; Model.reconstruct runs an entry on the
    model already open, its own options over the common ones, as the batch does."""
    manifest = tmp_path / "m.csv"
    manifest.write_text(
        f'input,name,every,outputs\n{tmp_path.parent},skip,,\n{SCENE},halves,2,"tum,run"\n'
    )
    bad = tmp_path / "bad.csv"
    bad.write_text("input,name,threads\nx,a,2\n")
    got = py.json(
        """
import json, os, sys, wint3r
entries = wint3r.read_manifest(sys.argv[1])
model = wint3r.Model(os.environ["TINY"], threads=1)
e = entries[1]
out = os.path.join(sys.argv[3], "halves")
summary = model.reconstruct(e["input"], out, args=e["args"],
                            common=["--outputs", "cameras,depth,run"], no_edge_filter=True)
errors = []
for call in (lambda: wint3r.read_manifest(sys.argv[2]),
             lambda: model.reconstruct(e["input"], out + "2", threads=2),
             lambda: model.reconstruct(e["input"], out + "3", args=["--every=often"])):
    try:
        call()
        errors.append(None)
    except wint3r.Error as err:
        errors.append([type(err).__name__, str(err)])
print(json.dumps([entries, summary["frames"], summary["threads"], sorted(os.listdir(out)),
                  errors]))
""",
        str(manifest),
        str(bad),
        str(tmp_path),
    )
    entries, frames, threads, files, errors = got
    assert [(e["line"], e["name"]) for e in entries] == [(2, "skip"), (3, "halves")]
    assert entries[1]["args"] == ["--every=2", "--outputs=tum,run"]
    assert frames == 4 and threads == 1
    # The entry's outputs, not the common ones.
    assert files == ["run.json", "trajectory.tum"]
    # The column that names a batch-wide option is refused at the header.
    assert errors[0][0] == "InputError" and "bad.csv line 1" in errors[0][1]
    assert "`threads`" in errors[0][1]
    assert errors[1][0] == "InputError" and "give it to wint3r.Model" in errors[1][1]
    assert errors[2][0] == "InputError" and "often" in errors[2][1]
