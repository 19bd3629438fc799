//! The Slurm workflow on a real single-node Slurm (Debian's `slurm-wlm` and `munge`, which
//! `.ci/run` installs): `scripts/slurm/local-cluster.sh` starts munged, slurmctld and slurmd
//! of the test's own; an array of 4 `clash eval --shard auto` tasks over 40 built-in
//! val_unseen episodes and the merge that depends on it give the summary of one process on
//! the same 40, and a task requeued while it runs resumes its shard with no duplicate.
//! Without Slurm this says "skipped" and passes, unless `CLASH_REQUIRE_SLURM=1` (CI).

mod common;

use common::{bin, ok};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const EPISODES: usize = 40;
const SHARDS: usize = 4;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn slurm_installed() -> bool {
    let have = |c: &str| {
        Command::new("sh")
            .args(["-c", &format!("PATH=$PATH:/usr/sbin:/sbin command -v {c}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    let missing: Vec<&str> = ["slurmctld", "slurmd", "sbatch", "munged"]
        .into_iter()
        .filter(|c| !have(c))
        .collect();
    if missing.is_empty() {
        return true;
    }
    assert!(
        std::env::var("CLASH_REQUIRE_SLURM").as_deref() != Ok("1"),
        "CLASH_REQUIRE_SLURM=1 but {} not installed (apt-get install slurm-wlm munge)",
        missing.join(", ")
    );
    eprintln!(
        "skipped: {} not installed (apt-get install slurm-wlm munge)",
        missing.join(", ")
    );
    false
}

/// A running local cluster, stopped on drop.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Self {
        let script = repo().join("scripts/slurm/local-cluster.sh");
        let out = Command::new("bash")
            .arg(&script)
            .arg("start")
            .arg(dir)
            .output()
            .expect("run local-cluster.sh");
        ok(out);
        Self {
            dir: dir.to_path_buf(),
            conf: dir.join("slurm.conf"),
        }
    }

    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// Stdout of a Slurm client command that must succeed.
    fn run(&self, program: &str, args: &[&str]) -> String {
        ok(self.cmd(program).args(args).output().expect(program))
    }

    /// The state of a job (`RUNNING`, `PENDING`, …), or `None` once it left the queue.
    fn state(&self, job: &str) -> Option<String> {
        let s = self.run("squeue", &["-h", "-j", job, "-o", "%T"]);
        s.lines().next().map(|l| l.trim().to_string())
    }

    fn logs(&self) -> String {
        let mut out = String::new();
        for name in ["slurmctld.log", "slurmd.log"] {
            let text = std::fs::read_to_string(self.dir.join(name)).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(15).collect();
            out.push_str(&format!("--- {name}:\n"));
            for l in tail.into_iter().rev() {
                out.push_str(l);
                out.push('\n');
            }
        }
        out
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.cmd("scancel").args(["--user", &whoami()]).output();
        let _ = Command::new("bash")
            .arg(repo().join("scripts/slurm/local-cluster.sh"))
            .arg("stop")
            .arg(&self.dir)
            .output();
    }
}

fn whoami() -> String {
    Command::new("id")
        .arg("-un")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|_| "root".into())
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .expect("json")
}

fn line_count(p: &Path) -> usize {
    std::fs::read_to_string(p)
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

#[test]
fn an_eval_array_with_a_requeued_task_merges_to_the_one_process_summary() {
    if !slurm_installed() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let limit = EPISODES.to_string();
    let eval_args = [
        "--split",
        "val_unseen",
        "--agent",
        "rsmp",
        "--limit",
        &limit,
    ];
    // The one-process run of the same episodes (it also makes the built-in dataset).
    let one = tmp.path().join("one");
    ok(bin()
        .arg("eval")
        .args(eval_args)
        .arg("--out")
        .arg(&one)
        .output()
        .expect("eval"));
    let cluster = Cluster::start(&tmp.path().join("cluster"));
    let run = tmp.path().join("slurm");
    // The jobs inherit this environment (sbatch --export=ALL): the binary's models and logs.
    let submit = bin()
        .get_envs()
        .fold(
            Command::new(repo().join("scripts/slurm/submit-eval.sh")),
            |mut c, (k, v)| {
                if let Some(v) = v {
                    c.env(k, v);
                }
                c
            },
        )
        .env("SLURM_CONF", &cluster.conf)
        .env("RUN", &run)
        .env("SHARDS", SHARDS.to_string())
        .env("CLASH", env!("CARGO_BIN_EXE_clash"))
        .env("SBATCH_OPTS", "--cpus-per-task=1")
        .args(eval_args)
        .output()
        .expect("submit-eval.sh");
    let text = ok(submit);
    // "eval array: 12 (4 tasks); merge: 13 (after all succeed) -> …"
    let ids: Vec<String> = text
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    let (array, merge) = (ids[0].clone(), ids[2].clone());
    // Requeue task 1 while it runs, once it has written an episode.
    let task = format!("{array}_1");
    let shard1 = run.join("shard-1/episodes.jsonl");
    let t0 = Instant::now();
    while !(cluster.state(&task).as_deref() == Some("RUNNING") && line_count(&shard1) >= 1) {
        assert!(
            cluster.state(&task).is_some(),
            "task 1 ended before it could be requeued ({} episodes)\n{}",
            line_count(&shard1),
            cluster.logs()
        );
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "task 1 never ran\n{}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let before = line_count(&shard1);
    cluster.run("scontrol", &["requeue", &task]);
    // A requeued job waits about two minutes before it is eligible again; start it now.
    let t0 = Instant::now();
    while !cluster
        .cmd("scontrol")
        .args(["update", &format!("jobid={task}"), "StartTime=now"])
        .output()
        .is_ok_and(|o| o.status.success())
    {
        assert!(t0.elapsed() < Duration::from_secs(60), "{}", cluster.logs());
        std::thread::sleep(Duration::from_millis(500));
    }
    let t0 = Instant::now();
    while cluster.state(&merge).is_some() {
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "the merge did not finish\n{}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let merged = run.join("merged/summary.json");
    assert!(
        merged.is_file(),
        "no merged summary; the merge log:\n{}",
        std::fs::read_dir(&run)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("slurm-"))
            .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
            .collect::<Vec<_>>()
            .join("\n")
    );
    assert_eq!(read_json(&merged), read_json(&one.join("summary.json")));
    // The requeued shard resumed: its 10 episodes once each, after the restart.
    assert_eq!(line_count(&shard1), EPISODES / SHARDS);
    let log = std::fs::read_to_string(
        std::fs::read_dir(&run)
            .expect("run")
            .flatten()
            .map(|e| e.path())
            .find(|p| p.to_string_lossy().ends_with("_1.log"))
            .expect("task 1's log"),
    )
    .expect("log");
    assert!(log.contains("(restart 1)"), "{log}");
    let resumed_with: Option<usize> = log
        .split(" already done)")
        .next()
        .and_then(|head| head.rsplit('(').next())
        .and_then(|k| k.trim().parse().ok());
    assert!(
        resumed_with.is_some_and(|k| k >= before && k < EPISODES / SHARDS),
        "the requeued task resumed its shard (it had {before} episodes when requeued): {log}"
    );
}
