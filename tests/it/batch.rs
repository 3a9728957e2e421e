//! `wint3r batch` on the committed tiny model and the frames of `samples/scene`, split into short
//! sequences: real runs of the binary, their folders and `batch.json` read back.

use crate::common;

use common::cli::{Run, read_json, reconstruct, wait_with_deadline, wint3r};

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_json::Value;

/// Copies frames `range` of samples/scene into `dir/name`; returns that folder.
fn sequence(dir: &Path, name: &str, range: std::ops::Range<usize>) -> PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    for i in range {
        let f = format!("{i:06}.jpg");
        std::fs::copy(common::repo().join("samples/scene").join(&f), out.join(&f)).unwrap();
    }
    out
}

/// `batch MANIFEST --out-root ROOT --models onnx/tiny` + `extra` (batch flags), then the
/// reconstruct options every sequence gets: this test's runtime library and 2 threads.
fn batch_args(manifest: &Path, root: &Path, extra: &[&str], common_opts: &[&str]) -> Vec<OsString> {
    let mut args: Vec<OsString> = vec![
        "batch".into(),
        manifest.into(),
        "--out-root".into(),
        root.into(),
        "--models".into(),
        common::tiny_dir().into(),
    ];
    args.extend(extra.iter().map(OsString::from));
    args.extend([
        "--ort-lib".into(),
        common::ort_lib().into(),
        "--threads".into(),
        "2".into(),
    ]);
    args.extend(common_opts.iter().map(OsString::from));
    args
}

fn batch(manifest: &Path, root: &Path, extra: &[&str], common_opts: &[&str]) -> Run {
    wint3r(batch_args(manifest, root, extra, common_opts))
}

/// [`batch`] with `env` set on the child only.
fn batch_env(manifest: &Path, root: &Path, extra: &[&str], env: &[(&str, &str)]) -> Run {
    let args = batch_args(manifest, root, extra, &["--outputs", "tum,run"]);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wint3r"));
    cmd.args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for var in [
        "JOB_COMPLETION_INDEX",
        "WINT3R_SHARD_COUNT",
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_STEP",
        "SLURM_ARRAY_TASK_COUNT",
    ] {
        cmd.env_remove(var);
    }
    cmd.envs(env.iter().copied());
    let mut child = cmd.spawn().expect("spawn wint3r");
    wait_with_deadline(&mut child, &args)
}

/// name → state of every sequence in a batch record.
fn states(record: &Value) -> Vec<(String, String)> {
    record["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["name"].as_str().unwrap().to_string(),
                s["state"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn csv_batch_matches_separate_runs_and_a_bad_sequence_fails_alone() {
    let dir = tempfile::tempdir().unwrap();
    let a = sequence(dir.path(), "in-a", 0..4);
    let b = sequence(dir.path(), "in-b", 3..8);
    let missing = dir.path().join("no-such-folder");
    // Not a video: bytes with no container in them.
    let broken = dir.path().join("broken.mp4");
    let junk: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
        .collect();
    std::fs::write(&broken, junk).unwrap();
    let manifest = dir.path().join("m.csv");
    std::fs::write(
        &manifest,
        format!(
            "input,name,every,no-edge-filter\n{},kitchen,,\n{},missing,,\n\"{}\",hall 2,2,true\n{},video,,\n",
            a.display(),
            missing.display(),
            b.display(),
            broken.display()
        ),
    )
    .unwrap();
    let root = dir.path().join("out");
    let common_opts = ["--outputs", "cameras,tum,run", "--max-depth", "2"];
    let run = batch(&manifest, &root, &[], &common_opts);
    // A missing input and a corrupt video are bad inputs: exit 2, as `reconstruct` gives them,
    // after the others ran.
    assert_eq!(run.code, Some(2), "{}", run.describe());
    assert!(
        run.stdout.contains("2 done") && run.stdout.contains("2 failed"),
        "{}",
        run.describe()
    );
    let record = read_json(&root.join("batch.json"));
    assert_eq!(
        states(&record),
        [
            ("kitchen".to_string(), "done".to_string()),
            ("missing".into(), "failed".into()),
            ("hall 2".into(), "done".into()),
            ("video".into(), "failed".into())
        ]
    );
    let video = &record["sequences"][3];
    assert!(
        video["error"].as_str().unwrap().contains("broken.mp4"),
        "{video}"
    );
    assert_eq!(video["exit_code"], 2);
    let failed = &record["sequences"][1];
    assert_eq!(failed["line"], 3);
    assert!(
        failed["error"].as_str().unwrap().contains("no-such-folder"),
        "{failed}"
    );
    assert_eq!(record["finished"], true);
    assert!(!root.join("missing").exists());
    // Nothing but the sequences and the record is left in the root.
    let mut left: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["batch.json", "hall 2", "kitchen"]);

    // The same inputs and options through `reconstruct`, one process each.
    for (input, name, extra) in [
        (&a, "kitchen", vec![]),
        (&b, "hall 2", vec!["--every", "2", "--no-edge-filter"]),
    ] {
        let single = dir.path().join(format!("single-{name}"));
        let mut args: Vec<&str> = common_opts.to_vec();
        args.extend(extra);
        reconstruct(input, &single, &args).assert_ok();
        for f in ["cameras.json", "trajectory.tum"] {
            assert_eq!(
                bytes(&root.join(name).join(f)),
                bytes(&single.join(f)),
                "{name}/{f} differs from a single run"
            );
        }
        let run_json = read_json(&root.join(name).join("run.json"));
        assert_eq!(run_json["complete"], true);
    }
    let hall = read_json(&root.join("hall 2/run.json"));
    assert_eq!(hall["frames"], 3, "--every 2 of 5 frames: {hall}");
}

#[test]
fn jsonl_options_and_resume_skips_complete_and_redoes_partial() {
    let dir = tempfile::tempdir().unwrap();
    let a = sequence(dir.path(), "in-a", 0..3);
    let b = sequence(dir.path(), "in-b", 3..6);
    let manifest = dir.path().join("m.jsonl");
    std::fs::write(
        &manifest,
        format!(
            "{{\"input\": {:?}, \"name\": \"a\"}}\n\n{{\"input\": {:?}, \"name\": \"b\", \
             \"options\": {{\"outputs\": [\"tum\", \"run\"], \"max-frames\": 2, \
             \"no-edge-filter\": true}}}}\n",
            a.display().to_string(),
            b.display().to_string()
        ),
    )
    .unwrap();
    let root = dir.path().join("out");
    let common_opts = ["--outputs", "cameras,tum,run"];
    let run = batch(&manifest, &root, &[], &common_opts);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    assert!(root.join("a/cameras.json").is_file());
    // b's own outputs replace the batch's: no cameras.json, two frames.
    assert!(!root.join("b/cameras.json").exists());
    let b_run = read_json(&root.join("b/run.json"));
    assert_eq!(b_run["frames"], 2);
    let a_tum = bytes(&root.join("a/trajectory.tum"));

    // b is now an unfinished run (a killed batch): its run.json says incomplete, and a stale
    // partial folder of another process lies beside it.
    let mut incomplete = b_run.clone();
    incomplete["complete"] = Value::Bool(false);
    std::fs::write(root.join("b/run.json"), incomplete.to_string()).unwrap();
    std::fs::write(root.join("b/stale-marker"), "old").unwrap();
    let stale = root.join(".b.partial-999999");
    std::fs::create_dir_all(&stale).unwrap();
    std::fs::write(stale.join("trajectory.tum"), "half").unwrap();
    // A marker in a: a skipped sequence is not touched.
    std::fs::write(root.join("a/kept-marker"), "kept").unwrap();

    let run = batch(&manifest, &root, &["--resume"], &common_opts);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    let record = read_json(&root.join("batch.json"));
    assert_eq!(
        states(&record),
        [
            ("a".to_string(), "skipped".to_string()),
            ("b".into(), "done".into())
        ]
    );
    assert!(root.join("a/kept-marker").is_file());
    assert_eq!(bytes(&root.join("a/trajectory.tum")), a_tum);
    assert!(!stale.exists(), "the stale partial is removed");
    // b was redone whole: the new folder holds nothing of the old one.
    assert!(!root.join("b/stale-marker").exists());
    assert_eq!(read_json(&root.join("b/run.json"))["complete"], true);
    assert_eq!(read_json(&root.join("b/run.json"))["frames"], 2);
}

#[test]
fn shards_cover_every_sequence_once_from_flags_and_job_arrays() {
    let dir = tempfile::tempdir().unwrap();
    let names = ["s0", "s1", "s2", "s3", "s4"];
    let mut manifest_text = String::from("input,name\n");
    for (i, n) in names.iter().enumerate() {
        let s = sequence(dir.path(), &format!("in-{n}"), i..i + 3);
        manifest_text.push_str(&format!("{},{n}\n", s.display()));
    }
    let manifest = dir.path().join("m.csv");
    std::fs::write(&manifest, manifest_text).unwrap();
    let root = dir.path().join("out");
    // Shard 0 by flag; shard 1 from a Slurm array numbered from 1 (task 2 of 1-3); shard 2 from
    // a Kubernetes Indexed Job.
    let runs = [
        batch_env(&manifest, &root, &["--shard", "0/3"], &[]),
        batch_env(
            &manifest,
            &root,
            &["--shard", "auto"],
            &[
                ("SLURM_ARRAY_TASK_ID", "2"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_COUNT", "3"),
            ],
        ),
        batch_env(
            &manifest,
            &root,
            &["--shard", "auto"],
            &[("JOB_COMPLETION_INDEX", "2"), ("WINT3R_SHARD_COUNT", "3")],
        ),
    ];
    let mut seen = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        assert_eq!(run.code, Some(0), "{}", run.describe());
        let record = read_json(&root.join(format!("batch.{i}-of-3.json")));
        assert_eq!(record["shard"]["index"], i);
        let got: Vec<String> = states(&record).into_iter().map(|(n, _)| n).collect();
        let want: Vec<String> = names
            .iter()
            .enumerate()
            .filter(|(p, _)| p % 3 == i)
            .map(|(_, n)| n.to_string())
            .collect();
        assert_eq!(got, want, "shard {i}");
        seen.extend(got);
    }
    seen.sort();
    assert_eq!(seen, names);
    for n in names {
        assert_eq!(read_json(&root.join(n).join("run.json"))["complete"], true);
    }
    // Without the variables, auto says what it looks for.
    let run = batch_env(&manifest, &root, &["--shard", "auto"], &[]);
    run.assert_fails(2, &["JOB_COMPLETION_INDEX", "SLURM_ARRAY_TASK_ID"]);
}

#[test]
fn bad_manifests_are_refused_naming_the_line_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let a = sequence(dir.path(), "in-a", 0..2);
    let a = a.display();
    let cases: [(&str, String, &[&str]); 8] = [
        (
            "m.csv",
            format!("input,name,colour\n{a},x,red\n"),
            &["line 1", "unknown option `colour`"],
        ),
        (
            "m.csv",
            format!("input,name,every\n{a},x,1\n{a},y,often\n"),
            &["line 3", "often"],
        ),
        (
            "m.csv",
            format!("input,name\n{a},x\n{a},y\n{a},x\n"),
            &["line 4", "\"x\" is given twice"],
        ),
        (
            "m.csv",
            format!("input,name\n{a},../escape\n"),
            &["line 2", "path separator"],
        ),
        (
            "m.csv",
            format!("input,name\n{a},..\n"),
            &["line 2", "\"..\""],
        ),
        (
            "m.csv",
            format!("input,name,threads\n{a},x,4\n"),
            &["line 1", "`threads`", "changes how the model opens"],
        ),
        (
            "m.csv",
            format!("input,name,state-every\n{a},x,2\n"),
            &[
                "line 1",
                "`state-every` is a single run's",
                "from its start",
            ],
        ),
        (
            "m.jsonl",
            format!(
                "{{\"input\": \"{a}\", \"name\": \"x\"}}\n{{\"input\": \"{a}\", \"name\": \"\"}}\n"
            ),
            &["line 2", "empty"],
        ),
    ];
    for (file, text, needles) in cases {
        let manifest = dir.path().join(file);
        std::fs::write(&manifest, &text).unwrap();
        let root = dir.path().join("out");
        let run = batch(&manifest, &root, &[], &[]);
        run.assert_fails(2, needles);
        assert!(!root.exists(), "nothing written for {text:?}");
    }
    // Nor for the whole batch: a sequence's state saves would die with its temporary folder.
    let manifest = dir.path().join("ok.csv");
    std::fs::write(&manifest, format!("input,name\n{a},x\n")).unwrap();
    let root = dir.path().join("out");
    let run = batch(&manifest, &root, &[], &["--state-every", "2"]);
    run.assert_fails(2, &["`state-every` is a single run's"]);
    assert!(!root.exists());
}

/// A batch killed (SIGKILL) in the middle of a sequence leaves the finished ones whole and a
/// `batch.json` that says which was running; `--resume` skips the first and redoes the other.
/// The second sequence is a named pipe that nobody writes, so the kill lands inside it.
#[test]
fn a_killed_batch_resumes_from_the_sequence_it_was_in() {
    let dir = tempfile::tempdir().unwrap();
    let a = sequence(dir.path(), "in-a", 0..3);
    let pipe = dir.path().join("in-b");
    let made = Command::new("mkfifo").arg(&pipe).status().expect("mkfifo");
    assert!(made.success());
    let manifest = dir.path().join("m.csv");
    std::fs::write(
        &manifest,
        format!(
            "input,name,read-timeout\n{},a,\n{},b,120\n",
            a.display(),
            pipe.display()
        ),
    )
    .unwrap();
    let root = dir.path().join("out");
    let args = batch_args(&manifest, &root, &[], &["--outputs", "tum,run"]);
    let mut child = common::cli::spawn(&args);
    let record = root.join("batch.json");
    let start = std::time::Instant::now();
    loop {
        let running = std::fs::read(&record)
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .is_some_and(|r| r["sequences"][1]["state"] == "running");
        if running {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the batch ended before its second sequence ran"
        );
        assert!(start.elapsed() < common::cli::DEADLINE, "b never started");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    child.kill().unwrap();
    child.wait().unwrap();
    // Unblocks the ffmpeg reading the pipe, if it opened it, so that it ends too.
    {
        use std::os::unix::fs::OpenOptionsExt;
        let _ = std::fs::OpenOptions::new()
            .write(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(&pipe);
    }
    let killed = read_json(&record);
    assert_eq!(
        states(&killed),
        [
            ("a".to_string(), "done".to_string()),
            ("b".into(), "running".into())
        ]
    );
    assert_eq!(killed["finished"], false);
    assert!(!root.join("b").exists(), "b is not in place half-done");
    let a_tum = bytes(&root.join("a/trajectory.tum"));

    // The pipe becomes a folder of frames; the batch resumes.
    std::fs::remove_file(&pipe).unwrap();
    sequence(dir.path(), "in-b", 3..6);
    let run = batch(&manifest, &root, &["--resume"], &["--outputs", "tum,run"]);
    assert_eq!(run.code, Some(0), "{}", run.describe());
    assert_eq!(
        states(&read_json(&record)),
        [
            ("a".to_string(), "skipped".to_string()),
            ("b".into(), "done".into())
        ]
    );
    assert_eq!(bytes(&root.join("a/trajectory.tum")), a_tum);
    assert_eq!(read_json(&root.join("b/run.json"))["frames"], 3);
    let hidden: Vec<String> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "left behind: {hidden:?}");
}
