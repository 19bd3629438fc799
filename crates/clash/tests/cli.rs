//! End-to-end tests of the `clash` binary: generation, checking, evaluation, resume, shards.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

mod common;
use common::{bin, copy_dir, generate, ok, weights};

const SMALL: &str = r#"{
  "scene_sets": [["train", 4], ["val_unseen", 2], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 30, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 1, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 6, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 2, "hide_goals": true}
  ]
}"#;

struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    data: PathBuf,
}

/// One small generated dataset shared by the tests of this file.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().to_path_buf();
        let data = generate(&root, SMALL, 3);
        Fixture {
            _tmp: tmp,
            root,
            data,
        }
    })
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .expect("json")
}

fn eval(args: &[&str], out: &Path) -> Output {
    let f = fixture();
    bin()
        .arg("eval")
        .arg("--data")
        .arg(&f.data)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run")
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).expect("prefix").to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn gen_is_byte_identical_for_the_same_seed_and_checks_clean() {
    let f = fixture();
    let again = f.root.join("again");
    ok(bin()
        .args(["gen", "--seed", "3", "--config"])
        .arg(f.root.join("small.json"))
        .arg("--out")
        .arg(&again)
        .output()
        .expect("run"));
    let a = files_under(&f.data);
    assert_eq!(a, files_under(&again));
    for split in ["train", "val_seen", "val_unseen", "test"] {
        assert!(a.contains(&PathBuf::from(format!("{split}/{split}.json.gz"))));
        assert!(a.contains(&PathBuf::from(format!("{split}/{split}_gt.json.gz"))));
    }
    for p in &a {
        assert!(
            std::fs::read(f.data.join(p)).expect("read")
                == std::fs::read(again.join(p)).expect("read"),
            "{} differs",
            p.display()
        );
    }
    let out = ok(bin()
        .args(["data", "check"])
        .arg(f.data.join("val_unseen/val_unseen.json.gz"))
        .output()
        .expect("run"));
    assert!(out.contains("episodes: 36"), "{out}");
    let out = ok(bin()
        .args(["data", "check"])
        .arg(f.data.join("test/test_gt.json.gz"))
        .output()
        .expect("run"));
    assert!(out.contains("episodes: 6"), "{out}");
    // A different seed gives different data.
    let other = f.root.join("other");
    ok(bin()
        .args(["gen", "--seed", "4", "--config"])
        .arg(f.root.join("small.json"))
        .arg("--out")
        .arg(&other)
        .output()
        .expect("run"));
    assert_ne!(
        std::fs::read(f.data.join("train/train.json.gz")).ok(),
        std::fs::read(other.join("train/train.json.gz")).ok()
    );
}

#[test]
fn oracle_succeeds_random_does_not_and_files_have_the_contract_fields() {
    let f = fixture();
    let out = f.root.join("run-oracle");
    let table = ok(eval(&["--split", "val_unseen", "--agent", "oracle"], &out));
    assert!(table.contains("| oracle | val_unseen |"), "{table}");
    let s = read_json(&out.join("summary.json"));
    for k in [
        "episodes",
        "tl",
        "ne",
        "osr",
        "sr",
        "spl",
        "ndtw",
        "sdtw",
        "steps",
        "collisions",
    ] {
        assert!(s.get(k).is_some(), "summary lacks {k}");
    }
    assert_eq!(s["episodes"], 36);
    assert!(
        s["sr"].as_f64().expect("sr") >= 0.99 && s["spl"].as_f64().expect("spl") >= 0.95,
        "{s}"
    );
    let line = std::fs::read_to_string(out.join("episodes.jsonl")).expect("jsonl");
    let first: Value = serde_json::from_str(line.lines().next().expect("a line")).expect("json");
    for k in [
        "episode_id",
        "tl",
        "ne",
        "osr",
        "sr",
        "spl",
        "ndtw",
        "sdtw",
        "steps",
        "collisions",
    ] {
        assert!(first.get(k).is_some(), "episode record lacks {k}");
    }
    // Leaderboard predictions: positions only where the agent moved, the last one stops.
    let preds = read_json(&out.join("predictions.json"));
    let obj = preds.as_object().expect("object");
    assert_eq!(obj.len(), 36);
    for traj in obj.values() {
        let pts = traj.as_array().expect("list");
        assert!(pts.last().and_then(|p| p["stop"].as_bool()) == Some(true));
        assert!(pts.iter().rev().skip(1).all(|p| p["stop"] == false));
        for w in pts.windows(2) {
            assert_ne!(w[0]["position"], w[1]["position"], "a repeated position");
        }
    }
    let rand_out = f.root.join("run-random");
    ok(eval(
        &["--split", "val_unseen", "--agent", "random"],
        &rand_out,
    ));
    let r = read_json(&rand_out.join("summary.json"));
    assert!(r["sr"].as_f64().expect("sr") < 0.1, "{r}");
}

#[test]
fn hierarchical_oracle_walks_with_every_controller() {
    let f = fixture();
    for c in ["map", "tryout", "slide"] {
        let out = f.root.join(format!("hier-{c}"));
        let table = ok(eval(
            &[
                "--split",
                "val_unseen",
                "--agent",
                "oracle-hier",
                "--waypoints",
                "lidar",
                "--controller",
                c,
            ],
            &out,
        ));
        assert!(
            table.contains(&format!("oracle-hier[lidar,{c}]")),
            "{table}"
        );
        let s = read_json(&out.join("summary.json"));
        assert!(s["sr"].as_f64().expect("sr") >= 0.8, "{c}: {s}");
    }
    // The shipped learned waypoint predictor.
    let out = f.root.join("hier-learned");
    ok(eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--waypoints",
            "learned",
            "--controller",
            "tryout",
        ],
        &out,
    ));
    let s = read_json(&out.join("summary.json"));
    assert!(s["sr"].as_f64().expect("sr") >= 0.7, "learned: {s}");
    let e = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--waypoints",
            "learned",
            "--waypoint-checkpoint",
            "/nonexistent",
        ],
        &f.root.join("hier-learned-missing"),
    );
    assert!(
        !e.status.success()
            && String::from_utf8_lossy(&e.stderr).contains("/nonexistent/config.json"),
        "{}",
        String::from_utf8_lossy(&e.stderr)
    );
    let e = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--controller",
            "nope",
        ],
        &f.root.join("hier-nope"),
    );
    // Typed choices: clap names the flag and lists every controller.
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        !e.status.success()
            && err.contains("invalid value 'nope' for '--controller")
            && err.contains("tryout, slide, map"),
        "{err}"
    );
}

#[test]
fn sliding_off_is_recorded_and_tryout_copes_with_it() {
    let f = fixture();
    let out = f.root.join("no-slide");
    ok(eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--controller",
            "tryout",
            "--no-sliding",
        ],
        &out,
    ));
    assert_eq!(
        read_json(&out.join("run.json"))["options"]["sliding"],
        "off"
    );
    assert!(
        read_json(&out.join("summary.json"))["sr"]
            .as_f64()
            .expect("sr")
            >= 0.8
    );
}

#[test]
fn train_waypoints_writes_a_checkpoint_that_eval_waypoints_reads() {
    let f = fixture();
    let ck = f.root.join("cwp");
    let out = ok(bin()
        .args([
            "train",
            "waypoints",
            "--samples",
            "60",
            "--val-samples",
            "20",
            "--steps",
            "10",
            "--data",
        ])
        .arg(&f.data)
        .arg("--out")
        .arg(&ck)
        .output()
        .expect("run"));
    assert!(out.contains("recall@0.5 m"), "{out}");
    assert!(ck.join("model.safetensors").is_file() && ck.join("config.json").is_file());
    let out = ok(bin()
        .args(["eval-waypoints", "--samples", "10", "--data"])
        .arg(&f.data)
        .arg("--checkpoint")
        .arg(&ck)
        .output()
        .expect("run"));
    assert!(out.contains("learned (CWP tiny, depth) | 10 |"), "{out}");
}

#[test]
fn results_do_not_depend_on_threads_and_shards_merge_to_the_whole() {
    let f = fixture();
    let one = f.root.join("t1");
    let two = f.root.join("t2");
    ok(eval(
        &[
            "--split",
            "train",
            "--agent",
            "random",
            "--limit",
            "60",
            "--threads",
            "1",
        ],
        &one,
    ));
    ok(eval(
        &[
            "--split",
            "train",
            "--agent",
            "random",
            "--limit",
            "60",
            "--threads",
            "2",
        ],
        &two,
    ));
    assert_eq!(
        read_json(&one.join("summary.json")),
        read_json(&two.join("summary.json"))
    );
    assert_eq!(
        read_json(&one.join("predictions.json")),
        read_json(&two.join("predictions.json"))
    );
    let s0 = f.root.join("s0");
    let s1 = f.root.join("s1");
    ok(eval(
        &[
            "--split", "train", "--agent", "random", "--limit", "60", "--shard", "0/2",
        ],
        &s0,
    ));
    ok(eval(
        &[
            "--split", "train", "--agent", "random", "--limit", "60", "--shard", "1/2",
        ],
        &s1,
    ));
    assert_eq!(read_json(&s0.join("summary.json"))["episodes"], 30);
    let merged = f.root.join("merged");
    ok(bin()
        .args(["merge", "--out"])
        .arg(&merged)
        .arg(&s0)
        .arg(&s1)
        .output()
        .expect("run"));
    let mut a = read_json(&merged.join("summary.json"));
    let b = read_json(&one.join("summary.json"));
    assert_eq!(
        a.as_object_mut().map(|o| o.len()),
        b.as_object().map(|o| o.len())
    );
    assert_eq!(a, b);
}

#[test]
fn a_run_killed_with_sigkill_resumes_to_the_same_summary() {
    let f = fixture();
    let full = f.root.join("full");
    ok(eval(
        &["--split", "train", "--agent", "random", "--threads", "1"],
        &full,
    ));
    let killed = f.root.join("killed");
    let mut child = bin()
        .arg("eval")
        .arg("--data")
        .arg(&f.data)
        .args([
            "--split",
            "train",
            "--agent",
            "random",
            "--threads",
            "1",
            "--out",
        ])
        .arg(&killed)
        .spawn()
        .expect("spawn");
    let jsonl = killed.join("episodes.jsonl");
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read_to_string(&jsonl)
            .map(|s| s.lines().count())
            .unwrap_or(0);
        if n >= 20 || t0.elapsed().as_secs() > 60 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    child.kill().expect("SIGKILL");
    let status = child.wait().expect("wait");
    assert!(
        !status.success(),
        "the run finished before it could be killed"
    );
    let done = std::fs::read_to_string(&jsonl)
        .map(|s| s.lines().count())
        .unwrap_or(0);
    assert!(done < 360, "all {done} episodes were done before the kill");
    // Restart: the same command continues where it stopped.
    let out = ok(eval(
        &["--split", "train", "--agent", "random", "--threads", "1"],
        &killed,
    ));
    assert!(out.contains("already done"), "{out}");
    assert_eq!(
        read_json(&full.join("summary.json")),
        read_json(&killed.join("summary.json"))
    );
    let lines = std::fs::read_to_string(&jsonl).expect("jsonl");
    assert_eq!(lines.lines().count(), 360, "episodes lost or repeated");
}

/// A clash run with `--trace-pvp` killed mid-run and resumed: trace.jsonl ends up with the
/// same decision lines as an uninterrupted run (each episode's lines are on disk before its
/// record), and every decision's visual prompt is a whole PNG at the path its line names.
#[test]
fn a_killed_clash_run_resumes_with_its_whole_trace_and_prompts() {
    let f = fixture();
    let args = [
        "--split",
        "val_unseen",
        "--agent",
        "clash",
        "--limit",
        "6",
        "--threads",
        "1",
        "--trace-pvp",
    ];
    let full = f.root.join("clash-full");
    ok(eval(&args, &full));
    let killed = f.root.join("clash-killed");
    let mut child = bin()
        .arg("eval")
        .arg("--data")
        .arg(&f.data)
        .args(args)
        .arg("--out")
        .arg(&killed)
        .spawn()
        .expect("spawn");
    let records = killed.join("episodes.jsonl");
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read_to_string(&records)
            .map(|s| s.lines().count())
            .unwrap_or(0);
        if n >= 2 || t0.elapsed().as_secs() > 120 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().expect("SIGKILL");
    assert!(
        !child.wait().expect("wait").success(),
        "the run finished before it could be killed"
    );
    let done = std::fs::read_to_string(&records)
        .map(|s| s.lines().count())
        .unwrap_or(0);
    assert!(
        (1..6).contains(&done),
        "{done} episodes were done at the kill"
    );
    // What the killed run wrote covers its finished episodes.
    let written: std::collections::BTreeSet<u64> = jsonl(&killed.join("trace.jsonl"))
        .iter()
        .map(|t| t["episode_id"].as_u64().expect("id"))
        .collect();
    for r in jsonl(&records) {
        let id = r["episode_id"].as_u64().expect("id");
        assert!(
            written.contains(&id),
            "episode {id} is done but has no trace lines"
        );
    }
    ok(eval(&args, &killed));
    let sorted = |dir: &Path| {
        let mut v = jsonl(&dir.join("trace.jsonl"));
        v.sort_by_key(|t| (t["episode_id"].as_u64(), t["step"].as_u64()));
        v
    };
    let (a, b) = (sorted(&full), sorted(&killed));
    assert_eq!(a.len(), b.len(), "decision lines lost or repeated");
    assert_eq!(a, b, "the resumed trace differs from the uninterrupted one");
    for t in &b {
        let rel = t["pvp"].as_str().unwrap_or_else(|| panic!("no pvp in {t}"));
        let img = image::open(killed.join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
        assert_eq!(img.width(), 1024, "{rel}");
    }
    let pngs = files_under(&killed.join("pvp"));
    assert_eq!(pngs.len(), b.len(), "stray or missing images: {pngs:?}");
}

#[test]
fn a_cut_last_line_is_repaired_on_resume() {
    let f = fixture();
    let run = f.root.join("cut");
    ok(eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle",
            "--limit",
            "10",
        ],
        &run,
    ));
    let jsonl = run.join("episodes.jsonl");
    let text = std::fs::read_to_string(&jsonl).expect("jsonl");
    let keep: Vec<&str> = text.lines().take(4).collect();
    let partial = &text.lines().nth(4).expect("line")[..30];
    std::fs::write(&jsonl, format!("{}\n{partial}", keep.join("\n"))).expect("write");
    let before = read_json(&run.join("summary.json"));
    ok(eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle",
            "--limit",
            "10",
        ],
        &run,
    ));
    assert_eq!(
        std::fs::read_to_string(&jsonl)
            .expect("jsonl")
            .lines()
            .count(),
        10
    );
    assert_eq!(before, read_json(&run.join("summary.json")));
    // Other arguments into the same run directory are refused.
    let e = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "random",
            "--limit",
            "10",
        ],
        &run,
    );
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("other arguments"));
}

#[test]
fn bad_inputs_fail_with_clear_errors() {
    let f = fixture();
    let e = eval(
        &["--split", "val_unseen", "--agent", "nosuch"],
        &f.root.join("x"),
    );
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        !e.status.success()
            && err.contains("invalid value 'nosuch' for '--agent")
            && err.contains("random, handcrafted, oracle, oracle-hier, rsmp, clash"),
        "{err}"
    );
    let e = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle",
            "--shard",
            "2/2",
        ],
        &f.root.join("y"),
    );
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("--shard"));
    let e = eval(&["--split", "test", "--agent", "oracle"], &f.root.join("z"));
    assert!(
        !e.status.success() && String::from_utf8_lossy(&e.stderr).contains("no goals"),
        "{}",
        String::from_utf8_lossy(&e.stderr)
    );
    let e = bin()
        .args(["data", "check"])
        .arg(f.root.join("nope.json.gz"))
        .output()
        .expect("run");
    assert!(!e.status.success() && String::from_utf8_lossy(&e.stderr).contains("nope.json.gz"));
}

#[test]
fn render_writes_pictures() {
    let f = fixture();
    let out = f.root.join("pics");
    let stdout = ok(bin()
        .arg("render")
        .arg("--data")
        .arg(&f.data)
        .args([
            "--split",
            "val_unseen",
            "--episode",
            "1",
            "--hier",
            "--pvp",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run"));
    for name in [
        "pvp.png",
        "panorama.png",
        "panorama_depth.png",
        "views.png",
        "depth_front.png",
        "lidar.png",
        "topdown.png",
        "topomap.png",
    ] {
        let p = out.join(name);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(bytes.starts_with(b"\x89PNG"), "{name} is not a PNG");
    }
    // The prompt image is as wide as asked, a quarter as tall (90° views), and differs from
    // the plain stitch only where it draws: its rear strips are washed out towards white.
    let pvp = image::open(out.join("pvp.png")).expect("pvp").to_rgb8();
    assert_eq!((pvp.width(), pvp.height()), (1024, 256));
    let washed = (0..256)
        .filter(|&y| pvp.get_pixel(3, y).0.iter().all(|&c| c >= 127))
        .count();
    assert!(
        washed > 200,
        "rear strip not washed out: {washed} of 256 pixels"
    );
    assert!(stdout.contains("g1:"), "no candidates listed: {stdout}");
    let map: Value = read_json(&out.join("topomap.json"));
    assert!(
        map["nodes"].as_object().is_some_and(|n| !n.is_empty()),
        "no visited nodes in the saved map"
    );
}

/// The shipped RSMP planner drives the hierarchical agent end to end: summary fields, a
/// label naming it, and every episode finishing with STOP or the step limit.
#[test]
fn rsmp_agent_runs_on_the_shipped_checkpoint() {
    let f = fixture();
    let out = f.root.join("run-rsmp");
    ok(eval(
        &["--split", "val_unseen", "--agent", "rsmp", "--limit", "4"],
        &out,
    ));
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["episodes"], 4);
    for k in ["sr", "spl", "ndtw", "ne", "tl"] {
        assert!(s[k].as_f64().is_some(), "summary lacks {k}: {s}");
    }
    let rows = std::fs::read_to_string(out.join("episodes.jsonl")).expect("jsonl");
    assert_eq!(rows.lines().count(), 4);
    let manifest = read_json(&out.join("run.json"));
    assert_eq!(manifest["options"]["planner"], "rsmp-tiny", "{manifest}");

    // Another checkpoint is named in the options; a missing one is a clear error.
    let missing = f.root.join("no-such-planner");
    let o = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "rsmp",
            "--limit",
            "1",
            "--checkpoint",
            missing.to_str().expect("utf8"),
        ],
        &f.root.join("run-rsmp-missing"),
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no-such-planner") && err.contains("clash train rsmp"),
        "{err}"
    );
}

/// `clash calibrate` on the fixture's first `limit` train episodes, all its scenes (another
/// dataset than the checkpoint's: none of them was trained on).
fn calibrate_on_train(limit: usize) -> std::process::Command {
    let mut c = bin();
    c.args(["calibrate", "--data"])
        .arg(&fixture().data)
        .args(["--split", "train", "--scenes", "all", "--limit"])
        .arg(limit.to_string());
    c
}

/// Calibration records: one JSON line per decision step, probabilities summing to one over
/// the candidates, the true index inside them.
#[test]
fn calibrate_writes_records_with_the_true_action() {
    let f = fixture();
    // Its own folder: calibrate takes the records' folder as its run folder (one writer),
    // and the other calibration tests run at the same time in `cal/`.
    let path = f.root.join("cal-teacher/records.jsonl");
    let stdout = ok(calibrate_on_train(6)
        .args(["--states", "teacher", "--fraction", "0.5", "--records"])
        .arg(&path)
        .output()
        .expect("run"));
    assert!(
        stdout.contains("decision steps (teacher states) from 6 episodes"),
        "{stdout}"
    );
    let text = std::fs::read_to_string(&path).expect("records");
    let rows: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert!(rows.len() >= 6, "{} rows", rows.len());
    let mut episodes = std::collections::BTreeSet::new();
    for r in &rows {
        let probs: Vec<f64> = r["probs"]
            .as_array()
            .expect("probs")
            .iter()
            .map(|p| p.as_f64().expect("f64"))
            .collect();
        let cands = r["candidates"].as_array().expect("candidates");
        assert_eq!(probs.len(), cands.len());
        assert_eq!(cands[0], "stop");
        assert!((probs.iter().sum::<f64>() - 1.0).abs() < 1e-4, "{r}");
        let t = r["true_index"].as_u64().expect("true_index") as usize;
        assert!(t < cands.len());
        episodes.insert(r["episode_id"].as_u64().expect("id"));
    }
    assert_eq!(episodes.len(), 6);
    // The teacher ends every episode with STOP: each episode's last record says stop.
    let mut last = std::collections::BTreeMap::new();
    for r in &rows {
        last.insert(r["episode_id"].as_u64(), r["true_index"].as_u64());
    }
    assert!(
        last.values().filter(|t| **t == Some(0)).count() >= 4,
        "{last:?}"
    );
}

/// The index of a calibration record's highest probability (the first on ties).
fn top_choice(r: &Value) -> usize {
    let p: Vec<f64> = r["probs"]
        .as_array()
        .expect("probs")
        .iter()
        .map(|x| x.as_f64().expect("f64"))
        .collect();
    (0..p.len()).fold(0, |b, i| if p[i] > p[b] { i } else { b })
}

/// With `--epsilon`, the JSON's held-out numbers agree with the held-out records written by
/// `--heldout-records`: the step count, the top-1 rate recomputed here from the records, and a
/// singleton ceiling at most ε above it (only the misses ε allows can add to the right top
/// choices); every record keeps a goal distance per candidate.
#[test]
fn calibrate_json_agrees_with_the_heldout_records() {
    let f = fixture();
    let json = f.root.join("cal/eps.json");
    let held = f.root.join("cal/held.jsonl");
    let stdout = ok(calibrate_on_train(4)
        .args(["--heldout-limit", "4", "--epsilon", "0.1", "--records"])
        .arg(f.root.join("cal/own.jsonl"))
        .arg("--json")
        .arg(&json)
        .arg("--heldout-records")
        .arg(&held)
        .output()
        .expect("run"));
    assert!(stdout.contains("singletons at coverage 0.900"), "{stdout}");
    let v = read_json(&json);
    let rows: Vec<Value> = std::fs::read_to_string(&held)
        .expect("held-out records")
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert!(!rows.is_empty());
    assert_eq!(v["heldout_steps"].as_u64(), Some(rows.len() as u64));
    let right = rows
        .iter()
        .filter(|r| Some(top_choice(r) as u64) == r["true_index"].as_u64())
        .count();
    let top1 = v["heldout_top1_rate"].as_f64().expect("heldout_top1_rate");
    assert!(
        (top1 - right as f64 / rows.len() as f64).abs() < 1e-12,
        "{v}"
    );
    // Near the teacher: the top choice, or one whose goal distance is at most 1 m longer.
    let near = rows
        .iter()
        .filter(|r| {
            let best = top_choice(r);
            let t = r["true_index"].as_u64().expect("true_index") as usize;
            let d = r["goal_distances_m"].as_array().expect("goal_distances_m");
            best == t
                || matches!((d[best].as_f64(), d[t].as_f64()), (Some(b), Some(g)) if b <= g + 1.0)
        })
        .count();
    let within = v["heldout_top1_within_1m_rate"]
        .as_f64()
        .expect("heldout_top1_within_1m_rate");
    assert!(
        (within - near as f64 / rows.len() as f64).abs() < 1e-12,
        "{v}"
    );
    assert!(within >= top1, "{v}");
    let ceiling = v["singleton_ceiling"].as_f64().expect("singleton_ceiling");
    assert!((0.0..=1.0).contains(&ceiling), "{v}");
    // The ceiling can exceed the top-1 rate by at most ε (the misses it may spend).
    assert!(ceiling <= top1 + 0.1 + 1e-9, "{v}");
    for r in &rows {
        let d = r["goal_distances_m"].as_array().expect("goal_distances_m");
        assert_eq!(
            d.len(),
            r["candidates"].as_array().expect("candidates").len()
        );
    }
}

/// Calibration settings out of range fail before any episode runs, naming the flag.
#[test]
fn calibrate_rejects_bad_epsilon_and_fraction_up_front() {
    let f = fixture();
    for (flag, value) in [
        ("--epsilon", "1.5"),
        ("--epsilon", "nan"),
        ("--fraction", "2"),
    ] {
        let out = bin()
            .args(["calibrate", "--data"])
            .arg(&f.data)
            .args([flag, value, "--records"])
            .arg(f.root.join("cal/bad.jsonl"))
            .output()
            .expect("run");
        assert!(!out.status.success(), "{flag} {value} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(flag), "{flag} {value}: {err}");
    }
}

/// A scripted OpenAI-compatible server on localhost: each request gets the next behaviour of
/// `script`, cyclically (`500`, `garbage`, `outside`, `slow`, `valid`). Returns the base URL.
fn scripted_server(script: Vec<&'static str>) -> String {
    use std::io::{BufRead, BufReader, Read, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr");
    std::thread::spawn(move || {
        // One thread per connection: a slow answer must not hold up the next request.
        for (k, stream) in listener.incoming().enumerate() {
            let Ok(mut stream) = stream else { continue };
            let what = script[k % script.len()];
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().expect("clone"));
                let mut len = 0usize;
                loop {
                    let mut line = String::new();
                    if reader.read_line(&mut line).unwrap_or(0) == 0 {
                        break;
                    }
                    let l = line.to_ascii_lowercase();
                    if let Some(v) = l.strip_prefix("content-length:") {
                        len = v.trim().parse().unwrap_or(0);
                    }
                    if line == "\r\n" {
                        break;
                    }
                }
                let mut body = vec![0u8; len];
                let _ = reader.read_exact(&mut body);
                let body = String::from_utf8_lossy(&body).to_string();
                // The first candidate id listed in the prompt's candidates, for a valid answer.
                let valid_id = body
                    .split("## Candidates")
                    .nth(1)
                    .unwrap_or("")
                    .split("\\n- ")
                    .nth(1)
                    .and_then(|s| s.split(':').next())
                    .unwrap_or("stop")
                    .to_string();
                let (status, content) = match what {
                    "500" => ("500 Internal Server Error", "oops".to_string()),
                    "garbage" => ("200 OK", chat("I would rather not say.")),
                    "outside" => (
                        "200 OK",
                        chat("{\"decision\": \"g999\", \"confidence\": 0.9}"),
                    ),
                    "slow" => {
                        std::thread::sleep(std::time::Duration::from_millis(3000));
                        (
                            "200 OK",
                            chat("{\"decision\": \"stop\", \"confidence\": 0.9}"),
                        )
                    }
                    _ => (
                        "200 OK",
                        chat(&format!(
                            "Reasoning... {{\"decision\": \"{valid_id}\", \"confidence\": 0.95}}"
                        )),
                    ),
                };
                let resp = format!(
                "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{content}",
                content.len()
            );
                let _ = stream.write_all(resp.as_bytes());
            });
        }
    });
    format!("http://{addr}/v1")
}

fn chat(text: &str) -> String {
    serde_json::json!({"choices": [{"message": {"role": "assistant", "content": text}}]})
        .to_string()
}

/// CLASH with a misbehaving server: every episode finishes, each kind of failure falls back
/// to RSMP and is counted, valid answers are used.
#[test]
fn clash_agent_survives_a_faulty_server_and_counts_fallbacks() {
    let f = fixture();
    let url = scripted_server(vec!["500", "garbage", "outside", "slow", "valid"]);
    let out = f.root.join("run-clash-faulty");
    let o = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "clash",
            "--limit",
            "4",
            "--threads",
            "1",
            "--rlmr",
            &url,
            "--rlmr-timeout",
            "1.0",
            "--rlmr-retries",
            "0",
            "--tau",
            "0.95",
            "--rlmr-no-images",
        ],
        &out,
    );
    let stdout = ok(o);
    assert!(stdout.contains("large model asked at"), "{stdout}");
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["episodes"], 4);
    let t = &s["agent_totals"];
    let calls = t["rlmr_calls"].as_f64().expect("calls");
    assert!(calls >= 5.0, "{s}");
    for k in [
        "fallback_http_5xx",
        "fallback_no_decision",
        "fallback_out_of_set",
        "fallback_timeout",
    ] {
        assert!(t[k].as_f64().unwrap_or(0.0) >= 1.0, "{k} not counted: {t}");
    }
    assert!(t["rlmr_answers"].as_f64().unwrap_or(0.0) >= 1.0, "{t}");
    // Every request was either used or counted as a fallback.
    assert_eq!(
        t["rlmr_answers"].as_f64().unwrap_or(0.0) + t["fallbacks"].as_f64().unwrap_or(0.0),
        t["rlmr_requests"].as_f64().expect("requests"),
        "{t}"
    );
    let rate = s["rlmr_call_rate"].as_f64().expect("rate");
    assert!((rate - calls / t["decisions"].as_f64().expect("d")).abs() < 1e-9);
    // The trace has one line per decision step, with the fallback reasons.
    let trace = std::fs::read_to_string(out.join("trace.jsonl")).expect("trace");
    let rows: Vec<Value> = trace
        .lines()
        .map(|l| serde_json::from_str(l).expect("json"))
        .collect();
    assert_eq!(rows.len() as f64, t["decisions"].as_f64().expect("d"));
    assert!(rows.iter().any(|r| r["fallback"]
        .as_str()
        .is_some_and(|x| x.contains("HTTP 500"))));
}

fn jsonl(p: &Path) -> Vec<Value> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// `clash study ucm --call-rates`: each trigger's threshold comes from the calibration states
/// alone (the same thresholds whatever episodes are evaluated, and each asks at its target
/// share of those states by the trigger's own rule, recomputed here); the rows carry the
/// contract's fields, the endpoints run, the curve is drawn, and evaluating on the
/// calibration split is refused.
#[test]
fn study_call_rates_choose_thresholds_on_calibration_states_only() {
    let f = fixture();
    // 400 synthetic states: distributions over 3–6 candidates of varied sharpness.
    let states = f.root.join("states.jsonl");
    let mut text = String::new();
    let mut probs_of = Vec::new();
    for i in 0..400u64 {
        let k = 3 + (i % 4) as usize;
        let sharp = 0.2 + (i % 17) as f64 * 0.35;
        let w: Vec<f64> = (0..k)
            .map(|j| (-(sharp * ((j as f64 + 1.0) + ((i * 7 + j as u64) % 5) as f64 * 0.3))).exp())
            .collect();
        let sum: f64 = w.iter().sum();
        let p: Vec<f64> = w.iter().map(|x| x / sum).collect();
        let ids: Vec<String> = (0..k).map(|j| format!("\"g{j}\"")).collect();
        text.push_str(&format!(
            "{{\"episode_id\":{},\"step\":{},\"candidates\":[{}],\"probs\":{:?},\"true_index\":0}}\n",
            i / 5,
            i % 5,
            ids.join(","),
            p
        ));
        probs_of.push(p);
    }
    std::fs::write(&states, text).expect("states");
    let study = |split: &str, out: &Path| {
        bin()
            .args(["study", "ucm", "--data"])
            .arg(&f.data)
            .args([
                "--split",
                split,
                "--limit",
                "2",
                "--rows",
                "rsmp",
                "--call-rates",
                "0.5",
                "--triggers",
                "conformal,entropy,random-ask",
                "--calibration-states",
            ])
            .arg(&states)
            .arg("--out")
            .arg(out)
            .output()
            .expect("run")
    };
    let a = f.root.join("rates-unseen");
    let b = f.root.join("rates-seen");
    ok(study("val_unseen", &a));
    ok(study("val_seen", &b));
    let rows_of = |dir: &Path| read_json(&dir.join("study.json"))["rows"].clone();
    let (ra, rb) = (rows_of(&a), rows_of(&b));
    let ra = ra.as_array().expect("rows");
    let rb = rb.as_array().expect("rows");
    // RSMP alone, three triggers at 50 %, RLMR-direct.
    assert_eq!(ra.len(), 5, "{ra:?}");
    for (x, y) in ra.iter().zip(rb) {
        for k in ["trigger", "target_call_rate", "call_rate", "sr", "spl"] {
            assert!(!x[k].is_null(), "{k} in {x}");
        }
        // Thresholds do not depend on the evaluated episodes.
        assert_eq!(x["strategy"], y["strategy"]);
        assert_eq!(x["calibration_call_rate"], y["calibration_call_rate"]);
    }
    let by = |t: &str| {
        ra.iter()
            .find(|r| r["trigger"] == t)
            .unwrap_or_else(|| panic!("{t} row"))
    };
    assert_eq!(by("never")["call_rate"].as_f64(), Some(0.0));
    assert_eq!(by("always")["call_rate"].as_f64(), Some(1.0));
    let tau = by("conformal")["strategy"]["Conformal"]["tau"]
        .as_f64()
        .expect("tau");
    let asks = probs_of
        .iter()
        .filter(|p| p.iter().filter(|&&q| 1.0 - q <= tau).count() != 1)
        .count();
    assert!(
        (asks as f64 / 400.0 - 0.5).abs() <= 1.0 / 400.0 + 1e-12,
        "τ {tau} asks at {asks} of 400"
    );
    let th = by("entropy")["strategy"]["Entropy"]["threshold"]
        .as_f64()
        .expect("threshold");
    let asks = probs_of
        .iter()
        .filter(|p| {
            let h: f64 = p.iter().map(|&q| -q * q.ln()).sum::<f64>() / (p.len() as f64).ln();
            let top = p.iter().cloned().fold(0.0, f64::max);
            h > th && top < 0.9
        })
        .count();
    // A state whose top probability reaches 0.9 never asks (its set is one candidate): the
    // most entropy can ask at here is the share of the others.
    let ceiling = probs_of
        .iter()
        .filter(|p| p.iter().cloned().fold(0.0, f64::max) < 0.9)
        .count() as f64
        / 400.0;
    let reach = ceiling.min(0.5);
    assert!(
        (asks as f64 / 400.0 - reach).abs() <= 1.0 / 400.0 + 1e-12,
        "entropy > {th} asks at {asks} of 400 (it can reach {reach})"
    );
    assert_eq!(
        by("entropy")["calibration_call_rate"].as_f64(),
        Some(asks as f64 / 400.0)
    );
    assert!(a.join("sr-vs-call-rate.svg").is_file());
    let md = std::fs::read_to_string(a.join("study.md")).expect("md");
    assert!(md.contains("exact McNemar p"), "{md}");
    // Calibrating on the evaluated split is refused.
    let out = bin()
        .args(["study", "ucm", "--data"])
        .arg(&f.data)
        .args([
            "--split",
            "train",
            "--limit",
            "2",
            "--rows",
            "rsmp",
            "--call-rates",
            "0.5",
            "--out",
        ])
        .arg(f.root.join("rates-bad"))
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("evaluated split"));
}

/// `clash study ucm`: one labelled row per strategy; the RSMP row is the plain `--agent rsmp`
/// run; the conformal τ is the calibration quantile recomputed here; and every traced step
/// of a conformal row follows Algorithm 1 (set, when to ask, α, fusion, argmax), recomputed
/// from the logged RSMP probabilities.
#[test]
fn study_ucm_rows_follow_algorithm_1() {
    let f = fixture();
    let out = f.root.join("study");
    let stdout = ok(bin()
        .args(["study", "ucm", "--data"])
        .arg(&f.data)
        .args([
            "--limit",
            "3",
            "--rows",
            "rsmp,rlmr,conformal",
            "--epsilons",
            "0.1",
            "--taus",
            "0.999",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run"));
    assert!(stdout.contains("simulated-oracle(p=0.8)"), "{stdout}");
    assert!(stdout.contains("privileged"), "{stdout}");
    let study = read_json(&out.join("study.json"));
    let rows = study["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 4, "{study}");
    assert_eq!(rows[0]["method"], "RSMP alone");
    assert_eq!(rows[0]["rlmr_call_rate"].as_f64(), Some(0.0));
    assert_eq!(rows[1]["rlmr_call_rate"].as_f64(), Some(1.0));
    assert!(std::fs::read_to_string(out.join("study.md"))
        .expect("md")
        .contains("| 2 | RLMR decides directly · simulated-oracle(p=0.8) |"));

    // The RSMP row is what `clash eval --agent rsmp` gives on the same episodes.
    let plain = f.root.join("study-plain-rsmp");
    ok(eval(
        &["--split", "val_unseen", "--agent", "rsmp", "--limit", "3"],
        &plain,
    ));
    let s = read_json(&plain.join("summary.json"));
    assert_eq!(rows[0]["sr"], s["sr"]);
    assert_eq!(rows[0]["spl"], s["spl"]);

    // τ at ε = 0.1: the ⌈(n+1)(1−ε)⌉-th smallest calibration score.
    let cal = read_json(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny/calibration.json"),
    );
    let mut scores = f64s(&cal["scores"]);
    scores.sort_by(f64::total_cmp);
    let k = (((scores.len() + 1) as f64) * 0.9).ceil() as usize;
    let tau = rows[2]["tau"].as_f64().expect("tau");
    assert_eq!(tau, scores[k - 1]);
    assert_eq!(rows[3]["tau"].as_f64(), Some(0.999));

    for row in &rows[2..] {
        let tau = row["tau"].as_f64().expect("tau");
        let run = PathBuf::from(row["run"].as_str().expect("run"));
        let steps = jsonl(&run.join("trace.jsonl"));
        assert!(!steps.is_empty());
        let mut asked = 0;
        for t in &steps {
            let ids: Vec<&str> = t["candidates"]
                .as_array()
                .expect("ids")
                .iter()
                .map(|x| x.as_str().expect("id"))
                .collect();
            let p = f64s(&t["rsmp_probs"]);
            let set: Vec<&str> = ids
                .iter()
                .zip(&p)
                .filter(|(_, &q)| 1.0 - q <= tau)
                .map(|(id, _)| *id)
                .collect();
            let logged: Vec<&str> = t["set"]
                .as_array()
                .expect("set")
                .iter()
                .map(|x| x.as_str().expect("id"))
                .collect();
            match set.len() {
                0 => assert_eq!(logged, ids, "an empty set asks about every candidate"),
                1 => {
                    assert_eq!(t["asked"], false, "{t}");
                    assert_eq!(t["choice"].as_str(), Some(set[0]));
                }
                _ => assert_eq!(logged, set, "{t}"),
            }
            if t["asked"] == true {
                asked += 1;
                if let (Some(d), Some(c)) =
                    (t["rlmr_decision"].as_str(), t["rlmr_confidence"].as_f64())
                {
                    let alpha = (logged.len() as f64 / 10.0).min(0.9);
                    assert!((t["alpha"].as_f64().expect("alpha") - alpha).abs() < 1e-12);
                    let fused: Vec<f64> = ids
                        .iter()
                        .zip(&p)
                        .map(|(id, q)| (1.0 - alpha) * q + if *id == d { alpha * c } else { 0.0 })
                        .collect();
                    let logged_fused = f64s(&t["fused_probs"]);
                    for (a, b) in fused.iter().zip(&logged_fused) {
                        assert!((a - b).abs() < 1e-9, "{fused:?} vs {logged_fused:?}");
                    }
                    let best = (0..fused.len())
                        .max_by(|&a, &b| fused[a].total_cmp(&fused[b]))
                        .expect("candidates");
                    assert_eq!(t["choice"].as_str(), Some(ids[best]), "{t}");
                }
            }
        }
        let rate = row["rlmr_call_rate"].as_f64().expect("rate");
        assert!((rate - asked as f64 / steps.len() as f64).abs() < 1e-9);
    }
}

/// `clash export sft`: from a recorded run, exactly the answers that match the geodesic label,
/// in LLaMA-Factory's ShareGPT layout with their images; a simulated reasoner's answers are
/// refused unless asked for.
#[test]
fn export_sft_keeps_the_correct_answers_with_their_images() {
    let f = fixture();
    let run = f.root.join("run-recorded");
    ok(eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "clash",
            "--limit",
            "3",
            "--strategy",
            "rlmr",
            "--rlmr-p",
            "0.6",
            "--rlmr-record",
        ],
        &run,
    ));
    let calls = jsonl(&run.join("rlmr_calls.jsonl"));
    let s = read_json(&run.join("summary.json"));
    assert_eq!(
        calls.len() as f64,
        s["agent_totals"]["rlmr_requests"]
            .as_f64()
            .expect("requests")
    );
    let correct = calls
        .iter()
        .filter(|c| c["decision"].is_string() && c["decision"] == c["oracle_best"])
        .count();
    assert!(
        correct > 0 && correct < calls.len(),
        "p = 0.6 should give both kinds"
    );

    let out = f.root.join("sft");
    let o = bin()
        .args(["export", "sft"])
        .arg(&run)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--allow-simulated"));

    ok(bin()
        .args(["export", "sft", "--allow-simulated"])
        .arg(&run)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run"));
    let data = read_json(&out.join("clash_sft.json"));
    let entries = data.as_array().expect("entries");
    assert_eq!(entries.len(), correct);
    for e in entries {
        let m = e["messages"].as_array().expect("messages");
        assert_eq!(m[0]["role"], "system");
        assert_eq!(m[1]["role"], "user");
        assert!(m[1]["content"]
            .as_str()
            .is_some_and(|u| u.starts_with("<image>") && u.contains("## Instruction")));
        assert_eq!(m[2]["role"], "assistant");
        let img = out.join(e["images"][0].as_str().expect("image"));
        let bytes = std::fs::read(&img).unwrap_or_else(|e| panic!("{}: {e}", img.display()));
        assert!(bytes.starts_with(b"\x89PNG"));
    }
    let info = read_json(&out.join("dataset_info.json"));
    assert_eq!(info["clash_sft"]["formatting"], "sharegpt");
    assert_eq!(info["clash_sft"]["columns"]["images"], "images");

    // A run without recorded calls is a clear error naming the flag.
    let o = bin()
        .args(["export", "sft", "--allow-simulated"])
        .arg(f.root.join("no-such-run"))
        .arg("--out")
        .arg(f.root.join("sft2"))
        .output()
        .expect("run");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--rlmr-record"));
}

/// The base URL of a real llama.cpp server (`scripts/llama-server.sh DIR` starts one and
/// prints it; CI sets `CLASH_LLAMA_URL` and `CLASH_REQUIRE_LLAMA=1`, so there the test
/// cannot be skipped).
fn llama_url() -> Option<String> {
    match std::env::var("CLASH_LLAMA_URL") {
        Ok(u) if !u.is_empty() => Some(u),
        _ => {
            assert!(
                std::env::var_os("CLASH_REQUIRE_LLAMA").is_none(),
                "CLASH_REQUIRE_LLAMA is set but CLASH_LLAMA_URL is not: start the server with scripts/llama-server.sh DIR"
            );
            eprintln!("skipped: set CLASH_LLAMA_URL (scripts/llama-server.sh DIR prints it) to run against a real llama.cpp server");
            None
        }
    }
}

/// The agent's counters of a run whose requests all reached the server: every request was
/// answered (the text parsed or was counted as unusable), none failed on the way.
fn assert_protocol_held(s: &Value) {
    let t = &s["agent_totals"];
    let get = |k: &str| t[k].as_f64().unwrap_or(0.0);
    assert!(get("rlmr_requests") >= 2.0, "{t}");
    for k in [
        "fallback_timeout",
        "fallback_http_5xx",
        "fallback_http_4xx",
        "fallback_transport",
        "fallback_bad_body",
        "fallback_cache_miss",
    ] {
        assert_eq!(get(k), 0.0, "{k}: {t}");
    }
    let parse_failures = get("fallback_no_decision") + get("fallback_out_of_set");
    assert_eq!(
        get("rlmr_answers") + parse_failures,
        get("rlmr_requests"),
        "{t}"
    );
    assert_eq!(get("fallbacks"), parse_failures, "{t}");
}

/// CLASH against llama.cpp's real OpenAI-compatible server (Gemma-3-270M, text-only, weak):
/// plain and streamed requests, the response cache and its replay without the server, the
/// recorded calls, and the timeout and unreachable-server fallbacks. Reasoning quality is
/// not tested — the model is far too small — only that every answer is read or counted.
#[test]
fn clash_agent_against_a_real_llama_cpp_server() {
    let Some(url) = llama_url() else { return };
    let f = fixture();
    let cache = f.root.join("llama-cache");
    let common = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "--split",
            "val_unseen",
            "--agent",
            "clash",
            "--limit",
            "2",
            "--threads",
            "1",
            "--strategy",
            "rlmr",
            "--rlmr-model",
            "gemma-3-270m",
            "--rlmr-no-images",
            "--rlmr-max-tokens",
            "96",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let run = |name: &str, extra: &[&str]| -> (PathBuf, Value) {
        let out = f.root.join(name);
        let args = common(extra);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(eval(&refs, &out));
        let s = read_json(&out.join("summary.json"));
        (out, s)
    };
    let cache_s = cache.to_str().expect("utf8");

    // Plain requests, cached and recorded.
    let (plain, s) = run(
        "llama-plain",
        &["--rlmr", &url, "--rlmr-cache", cache_s, "--rlmr-record"],
    );
    assert_eq!(s["episodes"], 2);
    assert_protocol_held(&s);
    let requests = s["agent_totals"]["rlmr_requests"]
        .as_f64()
        .expect("requests") as usize;
    let calls = jsonl(&plain.join("rlmr_calls.jsonl"));
    assert_eq!(calls.len(), requests);
    for c in &calls {
        assert!(c["answer"].as_str().is_some_and(|a| !a.is_empty()), "{c}");
        assert!(c["user"]
            .as_str()
            .is_some_and(|u| u.contains("## Candidates")));
        assert_eq!(c["reasoner"], "vlm:gemma-3-270m");
    }
    let cached = std::fs::read_dir(&cache).expect("cache").count();
    assert!(cached >= 1 && cached <= requests, "{cached} cache files");

    // Replay from the cache alone, against an address where nothing listens: the same run.
    let (_, replay) = run(
        "llama-replay",
        &[
            "--rlmr",
            "http://127.0.0.1:9/v1",
            "--rlmr-cache",
            cache_s,
            "--rlmr-cache-only",
        ],
    );
    for k in ["sr", "spl", "ne", "tl", "agent_totals"] {
        assert_eq!(replay[k], s[k], "{k} differs on replay");
    }

    // Streamed (server-sent events): the same protocol guarantees, and at temperature 0 the
    // first answer is the plain one's text.
    let (streamed, s2) = run("llama-stream", &["--rlmr", &url, "--rlmr-stream"]);
    assert_protocol_held(&s2);
    let first = |dir: &Path| -> Value {
        jsonl(&dir.join("trace.jsonl"))
            .into_iter()
            .find(|t| t["asked"] == true)
            .expect("an asked step")
    };
    assert_eq!(first(&streamed)["rlmr_text"], first(&plain)["rlmr_text"]);

    // A timeout shorter than any answer: every request falls back and is counted.
    let (_, s3) = run(
        "llama-timeout",
        &[
            "--rlmr",
            &url,
            "--rlmr-timeout",
            "0.01",
            "--rlmr-retries",
            "0",
        ],
    );
    let t = &s3["agent_totals"];
    assert_eq!(s3["episodes"], 2);
    assert!(t["fallback_timeout"].as_f64().unwrap_or(0.0) >= 1.0, "{t}");
    assert_eq!(t["fallbacks"], t["rlmr_requests"], "{t}");

    // Nothing listening: transport fallbacks, every episode still finishes.
    let (_, s4) = run(
        "llama-down",
        &["--rlmr", "http://127.0.0.1:9/v1", "--rlmr-retries", "1"],
    );
    assert_eq!(s4["episodes"], 2);
    let t = &s4["agent_totals"];
    assert_eq!(t["fallback_transport"], t["rlmr_requests"], "{t}");
}

/// The view CNN stage alone (`--cnn-only`, text encoder copied from the shipped planner so no
/// download is needed): it reports held-out room and object scores, writes a CNN that loads
/// as the recipe asked for, and stops before DAgger; renders smaller than the CNN's input
/// are refused before anything is rendered.
#[test]
fn train_rsmp_cnn_only_reports_the_view_cnn_and_stops() {
    let f = fixture();
    let out = f.root.join("cnn-only");
    copy_dir(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny/text"),
        &out.join("text"),
    );
    let train_cnn = |extra: &[&str]| {
        bin()
            .args(["train", "rsmp", "--cnn-only", "--view-cnn", "patch64"])
            .args(extra)
            .arg("--data")
            .arg(&f.data)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run")
    };
    let bad = train_cnn(&["--render-rgb-px", "48"]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("render_rgb_px 48 must be at least the view CNN's 64 px"),
        "{err}"
    );
    assert!(!out.join("cnn.safetensors").exists());

    let report = ok(train_cnn(&[
        "--render-rgb-px",
        "64",
        "--cnn-panoramas",
        "12",
        "--cnn-steps",
        "3",
        "--calibration-scenes",
        "1",
    ]));
    assert!(
        report.contains("val_unseen room accuracy")
            && report.contains("category+colour recall")
            && report.contains("at 64 px"),
        "{report}"
    );
    assert!(report.contains("stopping there"), "{report}");
    assert!(out.join("cnn.safetensors").is_file());
    assert!(
        !out.join("rsmp.safetensors").exists() && !out.join("dictionaries.safetensors").exists()
    );
    let visual = clash_train::rsmp::labels::ViewCnnRecipe::Patch64.visual();
    clash_rsmp::checkpoint::load_module(&out.join("cnn.safetensors"), |vb| {
        clash_rsmp::visual::ViewCnn::new(visual, vb)
    })
    .expect("the patch CNN loads at 64 px with the colour labels");
    // The shipped recipe's CNN has another shape: the file is not that one.
    assert!(
        clash_rsmp::checkpoint::load_module(&out.join("cnn.safetensors"), |vb| {
            clash_rsmp::visual::ViewCnn::new(clash_train::rsmp::labels::visual_config(), vb)
        })
        .is_err()
    );
}

/// The same training command trains the same network: two runs give byte-identical
/// weights (dropout's masks come from the run's seed; candle's own come from entropy, and
/// before that the weights differed from the first step).
#[test]
fn train_rsmp_twice_gives_the_same_weights() {
    let f = fixture();
    let init = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let train = |out: &Path| {
        ok(bin()
            .args([
                "train",
                "rsmp",
                "--rounds",
                "1",
                "--episodes-per-round",
                "3",
            ])
            .args([
                "--steps-per-round",
                "3",
                "--warmup-steps",
                "1",
                "--batch",
                "4",
            ])
            .args(["--eval-episodes", "0", "--calibration-scenes", "0"])
            .arg("--init")
            .arg(&init)
            .arg("--data")
            .arg(&f.data)
            .arg("--out")
            .arg(out)
            .output()
            .expect("run"));
        weights(&out.join("rsmp.safetensors"))
    };
    let (a, b) = (train(&f.root.join("same-a")), train(&f.root.join("same-b")));
    let shipped = weights(&init.join("rsmp.safetensors"));
    assert_ne!(
        a, shipped,
        "three optimiser steps left the weights as they were"
    );
    let differ: Vec<&String> = a.keys().filter(|k| a.get(*k) != b.get(*k)).collect();
    assert!(
        differ.is_empty() && a.len() == b.len(),
        "two runs of the same command gave different weights: {} of {} tensors differ ({:?}…)",
        differ.len(),
        a.len(),
        &differ[..differ.len().min(3)]
    );
}

/// The instruction probe and short rollouts: the probe's scores are reported and kept in
/// the learning curve, `--max-decisions 1` labels each episode's first decision only, and
/// both are in the provenance's command.
#[test]
fn train_rsmp_probes_the_instruction_and_cuts_rollouts_short() {
    let f = fixture();
    let init = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let out = f.root.join("probe");
    let train = |extra: &[&str]| {
        bin()
            .args([
                "train",
                "rsmp",
                "--rounds",
                "1",
                "--episodes-per-round",
                "3",
            ])
            .args([
                "--steps-per-round",
                "2",
                "--warmup-steps",
                "1",
                "--eval-episodes",
                "0",
            ])
            .args(["--calibration-scenes", "0"])
            .args(extra)
            .arg("--init")
            .arg(&init)
            .arg("--data")
            .arg(&f.data)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run")
    };
    let bad = train(&["--max-decisions", "0"]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("max_decisions 0"), "{err}");

    let report = ok(train(&["--max-decisions", "1", "--probe-episodes", "6"]));
    // One labelled decision per episode at most (none where no ghost has a finite distance).
    let steps: usize = report
        .lines()
        .find_map(|l| {
            l.strip_prefix("round 0: ")?
                .split(" decision steps from 3 episodes")
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no round-0 collection line in {report}"));
    assert!((1..=3).contains(&steps), "{report}");
    assert!(report.contains("instruction probe top-1"), "{report}");
    let state = read_json(&out.join("state.json"));
    let probe = &state["history"][0]["probe"];
    let states = probe["states"].as_u64().expect("probe states");
    assert!(states >= 3, "{probe}");
    for k in ["top1_given", "top1_shuffled"] {
        let v = probe[k].as_f64().expect(k);
        assert!((0.0..=1.0).contains(&v), "{k} {v}");
        // A share of the probe's states.
        assert!(
            (v * states as f64 - (v * states as f64).round()).abs() < 1e-6,
            "{k} {v}"
        );
    }
    for k in ["nll_given", "nll_shuffled"] {
        assert!(
            probe[k].as_f64().is_some_and(|v| v.is_finite() && v > 0.0),
            "{probe}"
        );
    }
    let cfg = read_json(&out.join("config.json"));
    let cmd = cfg["provenance"]["command"].as_str().expect("command");
    assert!(
        cmd.contains("--max-decisions 1") && cmd.contains("--probe-episodes 6"),
        "{cmd}"
    );
}

/// `clash probe`: the table row and the JSON agree, the shares are shares of the states, and
/// a probe of one route (no other instruction to give) is refused by name.
#[test]
fn probe_scores_a_checkpoint_with_own_and_shuffled_instructions() {
    let f = fixture();
    let json = f.root.join("probe.json");
    let probe = |n: &str| {
        bin()
            .args(["probe", "--episodes", n, "--json"])
            .arg(&json)
            .arg("--data")
            .arg(&f.data)
            .output()
            .expect("run")
    };
    let table = ok(probe("6"));
    let v = read_json(&json);
    let states = v["states"].as_u64().expect("states") as f64;
    assert!(states >= 6.0, "{v}");
    let (own, shuffled) = (
        v["top1_given"].as_f64().expect("own"),
        v["top1_shuffled"].as_f64().expect("shuffled"),
    );
    for share in [own, shuffled] {
        assert!(
            (share * states - (share * states).round()).abs() < 1e-6,
            "{v}"
        );
    }
    assert_eq!(v["episodes"], 6);
    assert!(v["top1_gap_se"].as_f64().is_some_and(|se| se >= 0.0), "{v}");
    let row = format!(
        " | val_unseen | 6 | {states} | {:.1} | {:.1} |",
        100.0 * own,
        100.0 * shuffled
    );
    assert!(table.contains(&row), "{table}\nlacks {row}");
    let bad = probe("3");
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("instruction probe cannot give each of its 3 episodes"),
        "{err}"
    );
}

/// Per-episode results of a run without the wall times (which vary between runs).
fn scores(out: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(out.join("episodes.jsonl")).expect("episodes.jsonl");
    let mut v: Vec<Value> = text
        .lines()
        .map(|l| {
            let mut r: Value = serde_json::from_str(l).expect("record");
            r.as_object_mut().expect("object").remove("wall_time_s");
            r
        })
        .collect();
    v.sort_by_key(|r| r["episode_id"].as_u64());
    v
}

#[test]
fn instruction_ablations_are_recorded_named_and_leave_the_scoring_alone() {
    let f = fixture();
    let args = |how: &str| {
        [
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--limit",
            "12",
            "--instructions",
            how,
        ]
        .map(String::from)
    };
    let run = |how: &str, out: &Path| eval(&args(how).each_ref().map(String::as_str), out);
    let given = f.root.join("instr-given");
    let shuffled = f.root.join("instr-shuffled");
    let t_given = ok(run("given", &given));
    let t_shuffled = ok(run("shuffled", &shuffled));
    // The row says what the agent was told; the given run's row is the usual one.
    assert!(
        t_shuffled.contains("oracle-hier[lidar,map] (instructions shuffled)"),
        "{t_shuffled}"
    );
    assert!(!t_given.contains("instructions"), "{t_given}");
    let m = read_json(&shuffled.join("run.json"));
    assert_eq!(m["options"]["instructions"], "shuffled", "{m}");
    assert!(read_json(&given.join("run.json"))["options"]
        .get("instructions")
        .is_none());
    // Same episodes, goals and paths: the privileged agent, which never reads the
    // instruction, scores exactly as with the given ones.
    assert_eq!(scores(&given), scores(&shuffled));
    // Resuming with another ablation is refused, naming the setting.
    let e = run("empty", &shuffled);
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(!e.status.success() && err.contains("instructions"), "{err}");
    // Three episodes of one route cannot read another route's instruction.
    let e = eval(
        &[
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--limit",
            "3",
            "--instructions",
            "shuffled",
        ],
        &f.root.join("instr-one-route"),
    );
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        !e.status.success() && err.contains("raise --limit"),
        "{err}"
    );
}

/// `clash bench rsmp --json`: every row carries its median; a ratio (rows PyTorch measured
/// in the same run, when python3 has torch) is clash's median over the `torch_median_ms`
/// beside it — on a clash row its own median, on a PyTorch row its baseline clash row's.
#[test]
fn bench_rsmp_rows_carry_medians_and_their_ratios() {
    let out = ok(bin()
        .args(["bench", "rsmp", "--iters", "2", "--json"])
        .output()
        .expect("run"));
    let rows: Vec<serde_json::Value> = serde_json::from_str(&out).expect("a JSON array of rows");
    let median = |id: &str| {
        rows.iter()
            .find(|r| r["id"] == id)
            .and_then(|r| r["median_ms"].as_f64())
    };
    for id in [
        "base_step",
        "base_instruction_memory",
        "base_step_unpacked",
        "base_instruction_memory_unpacked",
        "shipped_text_encoder",
    ] {
        assert!(median(id).is_some_and(|m| m > 0.0), "{id}: {rows:?}");
    }
    for r in &rows {
        assert!(r["median_ms"].as_f64().is_some_and(|m| m > 0.0), "{r}");
        let Some(ratio) = r["ratio"].as_f64() else {
            continue;
        };
        let torch = r["torch_median_ms"].as_f64().expect("torch_median_ms");
        let id = r["id"].as_str().unwrap_or_default();
        let base = r["baseline"].as_str().expect("baseline");
        let clash = if id.starts_with("torch_") {
            assert_eq!(r["median_ms"].as_f64(), Some(torch), "{r}");
            median(base).expect("the baseline row")
        } else {
            assert_eq!(median(base), Some(torch), "{r}");
            r["median_ms"].as_f64().unwrap_or(f64::NAN)
        };
        assert!((ratio - clash / torch).abs() < 1e-9, "{r}");
    }
}

/// `clash bench train`: both implementations take the same steps (their first losses agree,
/// and both go on to train), and the JSON carries every timing and the ratios.
#[test]
fn bench_train_times_both_implementations_of_the_same_step() {
    let f = fixture();
    let init = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let out = ok(bin()
        .args([
            "bench",
            "train",
            "--episodes",
            "3",
            "--steps",
            "2",
            "--json",
        ])
        .env_remove("CANDLE_NUM_THREADS")
        .arg("--planner")
        .arg(&init)
        .arg("--data")
        .arg(&f.data)
        .output()
        .expect("run"));
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(v["steps"], 2);
    assert_eq!(v["batch"], 16);
    assert_eq!(
        v["candle_num_threads"], "1",
        "clash runs candle's elementwise ops on one thread"
    );
    assert!(v["buffer"].as_u64().unwrap_or(0) > 0);
    let rel = v["first_step_loss_rel_diff"]
        .as_f64()
        .expect("loss difference");
    assert!(rel < 1e-3, "{rel}");
    for mode in ["composed", "fused"] {
        assert_eq!(
            v[mode]["step_ms"].as_array().map(Vec::len),
            Some(2),
            "{mode}"
        );
        // 3 warm-up + 2 timed steps, every loss finite and positive.
        let losses = v[mode]["losses"].as_array().expect("losses");
        assert_eq!(losses.len(), 5);
        assert!(losses
            .iter()
            .flat_map(|l| l.as_array().expect("three"))
            .all(|x| x.as_f64().is_some_and(|x| x.is_finite() && x > 0.0)));
    }
    for part in ["step", "forward_backward", "optimiser"] {
        let m = &v["median_ms"][part];
        let (c, fz, s) = (
            m["composed"].as_f64().expect("composed"),
            m["fused"].as_f64().expect("fused"),
            m["speedup"].as_f64().expect("speedup"),
        );
        assert!(
            c > 0.0 && fz > 0.0 && (s - c / fz).abs() < 1e-9,
            "{part}: {m}"
        );
    }
    // Every row carries its median; the PyTorch row (when python3 has torch) its torch
    // median and the ratio, after the two first-step losses agreed.
    let rows = v["rows"].as_array().expect("rows");
    assert!(rows.iter().any(|r| r["what"] == "step"), "{rows:?}");
    for r in rows {
        assert!(r["median_ms"].as_f64().is_some_and(|m| m > 0.0), "{r}");
        if let Some(t) = r["torch_median_ms"].as_f64() {
            let ratio = r["ratio"].as_f64().expect("ratio");
            let m = r["median_ms"].as_f64().unwrap_or(f64::NAN);
            assert!(t > 0.0 && (ratio - m / t).abs() < 1e-9, "{r}");
            assert!(v["torch"]["first_step_loss_rel_diff"]
                .as_f64()
                .is_some_and(|d| d < 1e-3));
        }
    }
    // Where candle counts two physical cores or more, the pool-on baseline ran in a child
    // process (on one there is no pool to turn off, and the field is absent).
    let pool = &v["pool_baseline"];
    if !pool.is_null() {
        assert!(
            pool["candle_num_threads"].as_u64().unwrap_or(0) >= 2,
            "{pool}"
        );
        for k in ["step_ms_composed", "step_ms_fused", "speedup_over_composed"] {
            assert!(pool[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {pool}");
        }
    }
}
