//! What a hostile user found (issue 12), each reproduced: goalless episodes, numeric flags,
//! resume with other settings, a gt file of another split, incomplete merges, NaN and
//! ill-configured checkpoints, a moved binary, OS errors printed twice, `--help`.

use serde_json::Value;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{bin, copy_dir, generate, ok};
use std::sync::OnceLock;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Failed with a message (not a panic: clap exits 2, the commands 1, a panic 101).
fn fails(out: Output) -> String {
    assert!(!out.status.success(), "accepted: {}", stderr(&out));
    assert_ne!(out.status.code(), Some(101), "panicked: {}", stderr(&out));
    stderr(&out)
}

const SMALL: &str = r#"{
  "scene_sets": [["train", 3], ["val_unseen", 2], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 4, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 6, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 2, "hide_goals": true}
  ]
}"#;

struct Fixture {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    data: PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().to_path_buf();
        let data = generate(&root, SMALL, 5);
        Fixture {
            _tmp: tmp,
            root,
            data,
        }
    })
}

fn read_gz_json(p: &Path) -> Value {
    let mut s = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(p).expect("open"))
        .read_to_string(&mut s)
        .expect("gunzip");
    serde_json::from_str(&s).expect("json")
}

fn write_gz_json(p: &Path, v: &Value) {
    let mut e = flate2::write::GzEncoder::new(
        std::fs::File::create(p).expect("create"),
        flate2::Compression::fast(),
    );
    e.write_all(v.to_string().as_bytes()).expect("write");
    e.finish().expect("finish");
}

/// A copy of the fixture's dataset (splits copied, scenes linked) to break.
fn data_copy(name: &str) -> PathBuf {
    let f = fixture();
    let d = f.root.join(name);
    for split in ["val_unseen", "val_seen"] {
        std::fs::create_dir_all(d.join(split)).expect("mkdir");
        for file in [format!("{split}.json.gz"), format!("{split}_gt.json.gz")] {
            std::fs::copy(f.data.join(split).join(&file), d.join(split).join(&file)).expect("copy");
        }
    }
    std::os::unix::fs::symlink(f.data.join("scenes"), d.join("scenes")).expect("link");
    d
}

fn eval_on(data: &Path, args: &[&str], out: &Path) -> Output {
    bin()
        .arg("eval")
        .arg("--data")
        .arg(data)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run")
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("json")
}

#[test]
fn an_episode_without_goals_is_refused_not_averaged_away() {
    let d = data_copy("nogoal");
    let path = d.join("val_unseen/val_unseen.json.gz");
    let mut v = read_gz_json(&path);
    let id = v["episodes"][2]["episode_id"].clone();
    v["episodes"][2]
        .as_object_mut()
        .expect("episode")
        .remove("goals");
    write_gz_json(&path, &v);
    let f = fixture();
    let e = fails(eval_on(
        &d,
        &["--split", "val_unseen", "--agent", "random", "--limit", "6"],
        &f.root.join("nogoal-run"),
    ));
    assert!(
        e.contains("goals") && e.contains(&format!("episode_id {id}")),
        "{e}"
    );
    let e = fails(
        bin()
            .args(["data", "check"])
            .arg(&path)
            .output()
            .expect("run"),
    );
    assert!(e.contains("goals"), "{e}");
    // A test split hides every goal: it reads, and eval says it cannot score it.
    let test = f.data.join("test/test.json.gz");
    ok(bin()
        .args(["data", "check"])
        .arg(&test)
        .output()
        .expect("run"));
    let e = fails(eval_on(
        &f.data,
        &["--split", "test", "--agent", "random"],
        &f.root.join("test-run"),
    ));
    assert!(e.contains("no goals"), "{e}");
}

#[test]
fn numeric_flags_are_checked_when_parsed() {
    let f = fixture();
    let out = f.root.join("flags");
    let base = ["--split", "val_unseen", "--agent", "clash", "--limit", "1"];
    for (flag, value) in [
        ("--rlmr-timeout", "inf"),
        ("--rlmr-timeout", "1e20"),
        ("--rlmr-timeout", "nan"),
        ("--rlmr-timeout", "0"),
        ("--rlmr-timeout", "-5"),
        ("--success-distance", "nan"),
        ("--tau", "1.5"),
        ("--epsilon", "0"),
        ("--mc-samples", "0"),
        ("--max-steps", "0"),
        ("--rlmr-temperature", "-1"),
        ("--rlmr-max-tokens", "0"),
    ] {
        // `--flag=value`, so that `-5` is a value and not a flag.
        let pair = format!("{flag}={value}");
        let mut args = base.to_vec();
        args.push(&pair);
        let e = fails(eval_on(&f.data, &args, &out));
        assert!(e.contains(flag), "{flag} {value}: {e}");
        assert!(
            !out.join("run.json").exists(),
            "{flag} {value} started a run"
        );
    }
    for (flag, value) in [("--fraction", "2"), ("--epsilon", "1.5")] {
        let e = fails(
            bin()
                .args(["calibrate", "--data"])
                .arg(&f.data)
                .args([flag, value])
                .output()
                .expect("run"),
        );
        assert!(e.contains(flag), "{flag} {value}: {e}");
    }
}

/// A port nothing listens on: every call fails at once (a counted fallback).
fn dead_url() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = l.local_addr().expect("addr").port();
    drop(l);
    format!("http://127.0.0.1:{port}/v1")
}

#[test]
fn resume_refuses_other_settings_and_names_them() {
    let f = fixture();
    let run = f.root.join("resume");
    let url = dead_url();
    let args = |temp: &'static str| {
        vec![
            "--split".to_string(),
            "val_unseen".into(),
            "--agent".into(),
            "clash".into(),
            "--limit".into(),
            "1".into(),
            "--tau".into(),
            "0.9".into(),
            "--rlmr".into(),
            url.clone(),
            "--rlmr-retries".into(),
            "0".into(),
            "--rlmr-temperature".into(),
            temp.into(),
        ]
    };
    let a0 = args("0");
    let a0: Vec<&str> = a0.iter().map(String::as_str).collect();
    ok(eval_on(&f.data, &a0, &run));
    let a1 = args("0.7");
    let a1: Vec<&str> = a1.iter().map(String::as_str).collect();
    let e = fails(eval_on(&f.data, &a1, &run));
    assert!(
        e.contains("rlmr_temperature: 0 in the run directory, 0.7 now"),
        "{e}"
    );
    assert!(!e.contains("RunManifest"), "a debug dump: {e}");
    // The shipped checkpoint named explicitly, by another path, is the same setting.
    let run = f.root.join("resume-rsmp");
    let base = ["--split", "val_unseen", "--agent", "rsmp", "--limit", "1"];
    ok(eval_on(&f.data, &base, &run));
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/../models/rsmp-tiny");
    let mut again = base.to_vec();
    let shipped = shipped.display().to_string();
    again.extend(["--checkpoint", &shipped]);
    let out = ok(eval_on(&f.data, &again, &run));
    assert!(out.contains("(1 already done)"), "{out}");
}

#[test]
fn a_gt_file_of_another_split_is_refused_and_a_missing_one_is_said() {
    let d = data_copy("wronggt");
    std::fs::copy(
        d.join("val_seen/val_seen_gt.json.gz"),
        d.join("val_unseen/val_unseen_gt.json.gz"),
    )
    .expect("copy");
    let f = fixture();
    let args = ["--split", "val_unseen", "--agent", "oracle", "--limit", "4"];
    let e = fails(eval_on(&d, &args, &f.root.join("wronggt-run")));
    assert!(
        e.contains("val_unseen_gt.json.gz") && e.contains("gt entry"),
        "{e}"
    );
    std::fs::remove_file(d.join("val_unseen/val_unseen_gt.json.gz")).expect("rm");
    let run = f.root.join("nogt-run");
    let o = eval_on(&d, &args, &run);
    let e = stderr(&o);
    ok(o);
    assert!(e.contains("nDTW and SDTW are left out"), "{e}");
    let s = read_json(&run.join("summary.json"));
    assert!(s["ndtw"].is_null() && s["sdtw"].is_null(), "{s}");
    assert_eq!(s["missing"]["ndtw"], 4);
    assert_eq!(s["planned_episodes"], 4);
    assert_eq!(s["complete"], true);
    assert!(s["sr"].is_number());
}

#[test]
fn merge_needs_every_shard_once_and_complete() {
    let f = fixture();
    let shard = |i: usize, seed: &str| {
        let dir = f.root.join(format!("m{i}-seed{seed}"));
        let s = format!("{i}/2");
        ok(eval_on(
            &f.data,
            &[
                "--split",
                "val_unseen",
                "--agent",
                "random",
                "--limit",
                "10",
                "--shard",
                &s,
                "--seed",
                seed,
            ],
            &dir,
        ));
        dir
    };
    let (s0, s1) = (shard(0, "0"), shard(1, "0"));
    let merge = |out: &Path, inputs: &[&Path]| {
        let mut c = bin();
        c.args(["merge", "--out"]).arg(out);
        for i in inputs {
            c.arg(i);
        }
        c.output().expect("run")
    };
    let out = f.root.join("merged");
    let e = fails(merge(&out, &[&s0]));
    assert!(e.contains("1/2") && e.contains("missing"), "{e}");
    let e = fails(merge(&out, &[&s0, &s0]));
    assert!(e.contains("twice"), "{e}");
    let e = fails(merge(&s0, &[&s0, &s1]));
    assert!(e.contains("one of the inputs"), "{e}");
    let other = shard(1, "3");
    let e = fails(merge(&out, &[&s0, &other]));
    assert!(e.contains("seed: 0 in") && e.contains(", 3 in"), "{e}");
    // A shard with an episode less, then with its last line cut.
    let jsonl = s1.join("episodes.jsonl");
    let clean = std::fs::read_to_string(&jsonl).expect("read");
    let lines: Vec<&str> = clean.lines().collect();
    std::fs::write(&jsonl, format!("{}\n", lines[1..].join("\n"))).expect("write");
    let e = fails(merge(&out, &[&s0, &s1]));
    assert!(e.contains("4 of its 5 episodes"), "{e}");
    std::fs::write(&jsonl, &clean[..clean.len() - 10]).expect("write");
    let e = fails(merge(&out, &[&s0, &s1]));
    assert!(e.contains("cut"), "{e}");
    std::fs::write(&jsonl, &clean).expect("write");
    ok(merge(&out, &[&s0, &s1]));
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["episodes"], 10);
    assert_eq!(s["complete"], true);
}

/// A copy of the shipped planner with one change to its config or weights.
fn broken_planner(name: &str, edit: impl FnOnce(&Path)) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let dst = fixture().root.join(name);
    copy_dir(&src, &dst);
    edit(&dst);
    dst
}

#[test]
fn nan_and_ill_configured_checkpoints_fail_before_any_episode() {
    let f = fixture();
    let nan = broken_planner("nan-planner", |d| {
        let p = d.join("rsmp.safetensors");
        let mut t = candle_core::safetensors::load(&p, &candle_core::Device::Cpu).expect("load");
        for v in t.values_mut() {
            *v = (v.ones_like().expect("ones") * f64::NAN).expect("nan");
        }
        candle_core::safetensors::save(&t, &p).expect("save");
    });
    let views = broken_planner("views-planner", |d| {
        let p = d.join("config.json");
        let mut c = read_json(&p);
        c["rsmp"]["views"] = 8.into();
        std::fs::write(&p, c.to_string()).expect("write");
    });
    for (dir, says) in [(&nan, "NaN"), (&views, "views 8")] {
        let run = f
            .root
            .join(format!("run-{}", dir.display().to_string().len()));
        let ckpt = dir.display().to_string();
        let e = fails(eval_on(
            &f.data,
            &[
                "--split",
                "val_unseen",
                "--agent",
                "rsmp",
                "--limit",
                "2",
                "--checkpoint",
                &ckpt,
            ],
            &run,
        ));
        assert!(e.contains(says) && e.contains(&ckpt), "{e}");
        assert!(!run.join("episodes.jsonl").exists(), "episodes ran: {e}");
    }
}

#[test]
fn a_moved_binary_finds_its_models_or_says_where_it_looked() {
    let f = fixture();
    let place = f.root.join("moved");
    std::fs::create_dir_all(place.join("bin")).expect("mkdir");
    std::fs::create_dir_all(place.join("empty")).expect("mkdir");
    let exe = place.join("bin/clash");
    std::fs::copy(env!("CARGO_BIN_EXE_clash"), &exe).expect("copy");
    // No user data folder of models: an empty XDG_DATA_HOME.
    let run = |models: Option<&Path>, args: &[String]| {
        let mut c = Command::new(&exe);
        c.current_dir(&place)
            .env_remove("CLASH_MODELS_DIR")
            .env("XDG_DATA_HOME", place.join("empty"))
            .args(args);
        if let Some(m) = models {
            c.env("CLASH_MODELS_DIR", m);
        }
        // The copy was open for writing; a process another test forked meanwhile holds that
        // descriptor until it execs, and exec'ing the copy then fails with "text file
        // busy" (ETXTBSY). That clears within milliseconds: retry for up to two seconds.
        for _ in 0..100 {
            match c.output() {
                Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy => {
                    std::thread::sleep(std::time::Duration::from_millis(20))
                }
                r => return r.expect("run"),
            }
        }
        panic!("{} stayed busy for two seconds", exe.display())
    };
    let eval = |out: &str| -> Vec<String> {
        let (data, out) = (f.data.display(), place.join(out).display().to_string());
        format!("eval --data {data} --split val_unseen --agent rsmp --limit 1 --out {out}")
            .split(' ')
            .map(String::from)
            .collect()
    };
    let list: Vec<String> = ["models", "list", "--json"].map(String::from).to_vec();
    let e = fails(run(Some(&place.join("empty")), &eval("r0")));
    assert!(
        e.contains("looked in")
            && e.contains("CLASH_MODELS_DIR")
            && e.contains("clash models install"),
        "{e}"
    );
    let models = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .canonicalize()
        .expect("models");
    ok(run(Some(&models), &eval("r1")));
    // Where `models list` says the planner is read from.
    #[derive(serde::Deserialize)]
    struct Located {
        name: String,
        found: Option<PathBuf>,
    }
    let rsmp_from = |out: Output| -> PathBuf {
        let text = ok(out);
        text.lines()
            .map(|l| serde_json::from_str::<Located>(l).expect("a models list line"))
            .find(|m| m.name == "rsmp-tiny")
            .and_then(|m| m.found)
            .unwrap_or_else(|| panic!("rsmp-tiny not found: {text}"))
    };
    // Alone, a moved binary reads the source tree it was built from (what `cargo install
    // --path` gives).
    let from = rsmp_from(run(None, &list));
    assert_eq!(from, models.join("rsmp-tiny"));
    ok(run(None, &eval("r2")));
    // Installed layout: PREFIX/bin/clash with PREFIX/share/clash/models comes first.
    std::fs::create_dir_all(place.join("share/clash")).expect("mkdir");
    std::os::unix::fs::symlink(&models, place.join("share/clash/models")).expect("link");
    let from = rsmp_from(run(None, &list));
    assert!(
        from.ends_with("share/clash/models/rsmp-tiny"),
        "{}",
        from.display()
    );
    ok(run(None, &eval("r3")));
}

#[test]
fn os_errors_are_printed_once_and_help_names_every_agent() {
    let e = fails(
        bin()
            .args(["data", "check", "/nonexistent/x.json.gz"])
            .output()
            .expect("run"),
    );
    assert_eq!(e.matches("No such file").count(), 1, "{e}");
    let help = ok(bin().args(["eval", "--help"]).output().expect("run"));
    assert!(help.contains("- clash:"), "{help}");
    assert!(help.contains("`--agent clash`"), "{help}");
}
