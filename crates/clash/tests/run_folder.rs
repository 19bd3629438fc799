//! One writer per run folder (issue 42): a second writer is refused naming the holder, a
//! killed writer leaves no stale lock, two writers started together never double-count, and
//! readers collapse or refuse an episode written twice (by a version before the lock).

mod common;

use common::{bin, generate, ok};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Output, Stdio};
use std::time::{Duration, Instant};

const SMALL: &str = r#"{
  "scene_sets": [["train", 2], ["val_unseen", 2], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 8, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 2, "hide_goals": true}
  ]
}"#;

const EPISODES: usize = 16;

fn eval(data: &Path, out: &Path, agent: &str) -> std::process::Command {
    let mut c = bin();
    c.args(["eval", "--split", "val_unseen", "--agent", agent, "--data"])
        .arg(data)
        .args(["--limit", &EPISODES.to_string()])
        .arg("--out")
        .arg(out);
    c
}

fn lines(out: &Path) -> Vec<Value> {
    // None yet when the writer was killed before its first episode.
    std::fs::read_to_string(out.join("episodes.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).expect("a record"))
        .collect()
}

fn summary_episodes(out: &Path) -> u64 {
    let s: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("json");
    s["episodes"].as_u64().expect("episodes")
}

fn ids(recs: &[Value]) -> std::collections::BTreeSet<u64> {
    recs.iter()
        .map(|r| r["episode_id"].as_u64().expect("id"))
        .collect()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Wait until `child` holds the run folder's lock (its holder line is written).
fn wait_locked(out: &Path, child: &mut Child) {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(out.join(".clash-lock")).unwrap_or_default();
        if text.contains(&format!("\"pid\":{}", child.id())) {
            return;
        }
        if let Ok(Some(st)) = child.try_wait() {
            panic!("clash eval ended ({st}) before it was seen holding the lock");
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no lock taken");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_second_writer_is_refused_naming_the_holder_and_nothing_is_counted_twice() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = generate(tmp.path(), SMALL, 3);
    let out = tmp.path().join("run");
    // The planner's run is slow enough (seconds) to be caught holding the folder.
    let mut first = eval(&data, &out, "rsmp")
        .args(["--threads", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("first writer");
    wait_locked(&out, &mut first);
    let t0 = Instant::now();
    let second = eval(&data, &out, "rsmp").output().expect("second writer");
    assert!(!second.status.success(), "a second writer ran");
    assert_ne!(second.status.code(), Some(101), "{}", stderr(&second));
    let e = stderr(&second);
    assert!(e.contains(&out.display().to_string()), "{e}");
    assert!(e.contains(&format!("pid {}", first.id())), "{e}");
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    assert!(e.contains(host.trim()), "{e}");
    assert!(
        t0.elapsed() < Duration::from_secs(20),
        "refused at once, not after waiting"
    );
    // SIGKILL the holder: the kernel frees the lock, and the rerun resumes.
    first.kill().expect("kill");
    let _ = first.wait();
    let done_before = lines(&out).len();
    let text = ok(eval(&data, &out, "rsmp").output().expect("resume"));
    assert!(
        text.contains(&format!("({done_before} already done)")),
        "{text}"
    );
    let recs = lines(&out);
    assert_eq!(recs.len(), EPISODES);
    assert_eq!(ids(&recs).len(), EPISODES);
    assert_eq!(summary_episodes(&out), EPISODES as u64);
}

#[test]
fn two_writers_started_together_never_double_count() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = generate(tmp.path(), SMALL, 4);
    let out = tmp.path().join("run");
    let spawn = || {
        eval(&data, &out, "oracle")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn")
    };
    let (a, b) = (spawn(), spawn());
    let (a, b) = (
        a.wait_with_output().expect("a"),
        b.wait_with_output().expect("b"),
    );
    // Either one was refused while the other wrote, or the later one found all done.
    for o in [&a, &b] {
        if !o.status.success() {
            assert!(
                stderr(o).contains("being written by another process"),
                "{}",
                stderr(o)
            );
        }
    }
    assert!(a.status.success() || b.status.success());
    let recs = lines(&out);
    assert_eq!(recs.len(), EPISODES, "lines in episodes.jsonl");
    assert_eq!(summary_episodes(&out), EPISODES as u64);
}

#[test]
fn an_episode_written_twice_is_collapsed_on_resume_and_refused_by_report_and_merge() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = generate(tmp.path(), SMALL, 5);
    let out = tmp.path().join("run");
    ok(eval(&data, &out, "oracle").output().expect("eval"));
    // What two unlocked writers left behind (the fault of issue 42): every line twice.
    let jsonl = out.join("episodes.jsonl");
    let text = std::fs::read_to_string(&jsonl).expect("read");
    std::fs::write(&jsonl, format!("{text}{text}")).expect("write");
    let report = bin()
        .arg("report")
        .arg(&out)
        .arg("--out")
        .arg(tmp.path().join("site"))
        .output()
        .expect("report");
    assert!(!report.status.success());
    let e = stderr(&report);
    assert!(e.contains("more than once") && e.contains("ids "), "{e}");
    let merged = bin()
        .args(["merge", "--out"])
        .arg(tmp.path().join("merged"))
        .arg(&out)
        .output()
        .expect("merge");
    assert!(!merged.status.success());
    assert!(
        stderr(&merged).contains("more than once"),
        "{}",
        stderr(&merged)
    );
    // The writer's resume keeps one line of each and says which ids it collapsed.
    let resumed = eval(&data, &out, "oracle").output().expect("resume");
    let e = stderr(&resumed);
    ok(resumed);
    assert!(
        e.contains(&format!("had {EPISODES} episodes written more than once")),
        "{e}"
    );
    assert_eq!(lines(&out).len(), EPISODES);
    assert_eq!(summary_episodes(&out), EPISODES as u64);
    ok(bin()
        .arg("report")
        .arg(&out)
        .arg("--out")
        .arg(tmp.path().join("site"))
        .output()
        .expect("report"));
}
