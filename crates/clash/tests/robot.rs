//! `clash robot` and `clash robot-sim` over a real ROS 1 master (Debian's `roscore`, which
//! `.ci/run` installs). Without `roscore` on the PATH these tests say so and pass, unless
//! `CLASH_REQUIRE_ROS=1` (CI sets it), where they fail.

mod common;

use common::{bin, ok};
use serde_json::Value;
use std::net::TcpListener;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A `roscore` of the test's own, on a free port, killed (with its children) on drop.
struct Roscore {
    child: Option<Child>,
    port: u16,
    home: tempfile::TempDir,
}

impl Roscore {
    fn uri(&self) -> String {
        format!("http://localhost:{}", self.port)
    }

    fn start(&mut self) {
        let child = Command::new("roscore")
            .args(["-p", &self.port.to_string()])
            .env("ROS_HOME", self.home.path())
            .env("ROS_LOG_DIR", self.home.path().join("log"))
            .env("ROS_MASTER_URI", self.uri())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("start roscore");
        self.child = Some(child);
        // The master answers once its XML-RPC port accepts connections and rosout is up.
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "roscore did not start"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        std::thread::sleep(Duration::from_millis(1500));
    }

    fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // roscore and its children (rosmaster, rosout) form the process group.
            let _ = Command::new("kill")
                .args(["-s", "INT", "--", &format!("-{}", c.id())])
                .stderr(Stdio::null())
                .status();
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(10) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = Command::new("kill")
                .args(["-s", "KILL", "--", &format!("-{}", c.id())])
                .stderr(Stdio::null())
                .status();
            let _ = c.wait();
        }
    }
}

impl Drop for Roscore {
    fn drop(&mut self) {
        self.stop();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// A running roscore, or `None` (test skipped) when ROS is not installed and not required.
fn roscore() -> Option<Roscore> {
    let have = Command::new("sh")
        .args(["-c", "command -v roscore"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var("CLASH_REQUIRE_ROS").as_deref() != Ok("1"),
            "CLASH_REQUIRE_ROS=1 but roscore is not installed (apt-get install ros-core)"
        );
        eprintln!("skipped: roscore is not installed (apt-get install ros-core python3-rospy)");
        return None;
    }
    let mut r = Roscore {
        child: None,
        port: free_port(),
        home: tempfile::tempdir().expect("tempdir"),
    };
    r.start();
    Some(r)
}

/// The rospy side's modules and the Debian package of each.
const ROSPY_MODULES: [(&str, &str); 7] = [
    ("rospy", "python3-rospy"),
    ("actionlib_msgs.msg", "python3-actionlib-msgs"),
    ("geometry_msgs.msg", "python3-geometry-msgs"),
    ("move_base_msgs.msg", "python3-move-base-msgs"),
    ("nav_msgs.msg", "python3-nav-msgs"),
    ("sensor_msgs.msg", "python3-sensor-msgs"),
    ("tf2_msgs.msg", "python3-tf2-msgs"),
];

/// Whether `/usr/bin/python3` imports every module a rospy node of these tests needs; when
/// one is missing the test is skipped naming the Debian packages to install (it fails so
/// under `CLASH_REQUIRE_ROS=1`), rather than failing later for a reason that hides this.
fn rospy_ready(modules: &[(&str, &str)]) -> bool {
    rospy_has(
        modules,
        std::env::var("CLASH_REQUIRE_ROS").as_deref() == Ok("1"),
    )
}

fn rospy_has(modules: &[(&str, &str)], required: bool) -> bool {
    let missing: Vec<&str> = modules
        .iter()
        .filter(|(m, _)| {
            !Command::new("/usr/bin/python3")
                .args(["-c", &format!("import {m}")])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
        .map(|(_, pkg)| *pkg)
        .collect();
    if missing.is_empty() {
        return true;
    }
    let what = format!(
        "the rospy side cannot import what it needs: apt-get install {}",
        missing.join(" ")
    );
    assert!(!required, "CLASH_REQUIRE_ROS=1 but {what}");
    eprintln!("skipped: {what}");
    false
}

/// A helper process's end for a failure message: its exit status (it is killed first if it
/// still runs) and the last lines of its stderr.
fn helper_end(name: &str, mut child: Child) -> String {
    // A helper that is dying gets a moment to finish, so its own status is the one shown.
    let t0 = Instant::now();
    while matches!(child.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_millis(500) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let running = matches!(child.try_wait(), Ok(None));
    if running {
        let _ = child.kill();
    }
    let out = child.wait_with_output();
    let (status, err) = match &out {
        Ok(o) => (
            o.status.to_string(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        ),
        Err(e) => (format!("unknown ({e})"), String::new()),
    };
    let tail: Vec<&str> = err.lines().rev().take(15).collect();
    let tail: Vec<&str> = tail.into_iter().rev().collect();
    format!(
        "{name} {} ({status}); the tail of its stderr:\n{}",
        if running {
            "was still running"
        } else {
            "had exited"
        },
        tail.join("\n")
    )
}

/// Wait until `clash robot` has connected (it creates `RUN/episodes.jsonl` right after
/// registering with the master and installing its Ctrl-C handler).
fn wait_connected(run: &Path) {
    let t0 = Instant::now();
    while !run.join("episodes.jsonl").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "clash robot did not connect"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn spawn(args: &[&str], master: &str) -> Child {
    bin()
        .args(args)
        .args(["--ros-master", master])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn clash")
}

fn wait_ok(c: Child, what: &str) -> String {
    ok(c.wait_with_output()
        .unwrap_or_else(|e| panic!("{what}: {e}")))
}

fn records(run: &Path) -> Vec<Value> {
    std::fs::read_to_string(run.join("episodes.jsonl"))
        .expect("episodes.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON record"))
        .collect()
}

fn summary(run: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).expect("summary"))
        .expect("summary JSON")
}

fn metric(s: &Value, name: &str) -> f64 {
    s["metrics"][name]
        .as_f64()
        .or_else(|| s[name].as_f64())
        .unwrap_or_else(|| panic!("{name} in {s}"))
}

fn stat(r: &Value, name: &str) -> f64 {
    r["agent_stats"][name].as_f64().unwrap_or(0.0)
}

/// Run `clash robot-sim` + `clash robot` on the first `n` val_unseen episodes; the robot run
/// folder and the sim's stdout.
fn over_ros(
    core: &Roscore,
    dir: &Path,
    n: usize,
    sim_extra: &[&str],
    robot_extra: &[&str],
) -> (PathBuf, String, String) {
    let master = core.uri();
    let limit = n.to_string();
    let mut sim_args = vec!["robot-sim", "--split", "val_unseen", "--limit", &limit];
    sim_args.extend_from_slice(sim_extra);
    let sim = spawn(&sim_args, &master);
    let run = dir.join("robot");
    let run_s = run.to_string_lossy().to_string();
    let mut robot_args = vec!["robot", "--out", &run_s, "--limit", &limit];
    robot_args.extend_from_slice(robot_extra);
    let robot = spawn(&robot_args, &master);
    let robot_out = wait_ok(robot, "clash robot");
    let sim_out = wait_ok(sim, "clash robot-sim");
    (run, sim_out, robot_out)
}

#[test]
fn robot_over_ros_scores_as_eval_does_on_the_same_episodes() {
    let Some(core) = roscore() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let n = 20;
    let (run, sim_out, _) = over_ros(&core, dir.path(), n, &[], &[]);
    let recs = records(&run);
    assert_eq!(recs.len(), n);
    for r in &recs {
        assert!(
            r["trajectory"].as_array().is_some_and(|t| t.len() >= 2),
            "episode {} has no recorded trajectory",
            r["episode_id"]
        );
        assert!(stat(r, "robot_goals_sent") >= 1.0);
        assert!(r["sr"].is_number(), "scored by the sim: {r}");
    }
    let decisions = std::fs::read_to_string(run.join("decisions.jsonl")).expect("decisions");
    assert!(decisions.lines().count() >= n);
    assert!(sim_out.contains("served 20 episodes"), "{sim_out}");
    // The same episodes through `clash eval`: the same waypoints, controller and planner,
    // and the planner's depth from the LiDAR as on the robot.
    let eval = dir.path().join("eval");
    ok(bin()
        .args([
            "eval",
            "--split",
            "val_unseen",
            "--agent",
            "rsmp",
            "--waypoints",
            "lidar",
            "--controller",
            "map",
            "--depth",
            "lidar",
            "--limit",
            &n.to_string(),
            "--out",
        ])
        .arg(&eval)
        .output()
        .expect("eval"));
    let (a, b) = (summary(&run), summary(&eval));
    let (sr_ros, sr_eval) = (metric(&a, "sr"), metric(&b, "sr"));
    let (spl_ros, spl_eval) = (metric(&a, "spl"), metric(&b, "spl"));
    eprintln!("over ROS: SR {sr_ros} SPL {spl_ros}; clash eval: SR {sr_eval} SPL {spl_eval}");
    // The views are cut from an equirectangular image instead of rendered as pinhole
    // views, so decisions can differ; over 20 episodes one episode is 5 points.
    assert!((sr_ros - sr_eval).abs() <= 0.15, "SR {sr_ros} vs {sr_eval}");
    assert!(
        (spl_ros - spl_eval).abs() <= 0.15,
        "SPL {spl_ros} vs {spl_eval}"
    );
}

#[test]
fn a_missing_message_package_is_named_and_a_dead_helper_shows_its_stderr() {
    // Not ROS itself: the checks that keep a half-installed ROS from failing for another reason.
    assert!(!rospy_has(
        &[("clash_test_no_such_module", "python3-clash-test-no-such")],
        false
    ));
    let msg = helper_end(
        "the helper",
        Command::new("sh")
            .args([
                "-c",
                "echo 'ModuleNotFoundError: move_base_msgs' >&2; exit 3",
            ])
            .stderr(Stdio::piped())
            .spawn()
            .expect("sh"),
    );
    assert!(msg.contains("exit status: 3"), "{msg}");
    assert!(msg.contains("ModuleNotFoundError: move_base_msgs"), "{msg}");
}

#[test]
fn a_rospy_robot_gets_move_base_goals_from_clash_robot() {
    let Some(core) = roscore() else { return };
    if !rospy_ready(&ROSPY_MODULES) {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let goals = dir.path().join("goals.jsonl");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/ros/rospy_robot.py");
    let py = Command::new("/usr/bin/python3")
        .arg(&script)
        .arg(&goals)
        .arg("120")
        .env("ROS_MASTER_URI", core.uri())
        .env("ROS_HOME", core.home.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the rospy robot");
    let run = dir.path().join("run");
    let out = bin()
        .args(["robot", "--out"])
        .arg(&run)
        .args([
            "--instruction",
            "Walk out of the doorway on your left and stop.",
            "--limit",
            "1",
            "--ros-master",
            &core.uri(),
        ])
        .output()
        .expect("robot");
    let py = helper_end("the rospy robot (tests/ros/rospy_robot.py)", py);
    assert!(
        out.status.success(),
        "clash robot failed ({}): {}\n{py}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let lines = std::fs::read_to_string(&goals)
        .unwrap_or_else(|e| panic!("the rospy side wrote no goals ({e}); {py}"));
    let first: Value =
        serde_json::from_str(lines.lines().next().expect("at least one goal")).expect("json");
    assert_eq!(first["frame"], "map");
    let (x, y) = (
        first["x"].as_f64().expect("x"),
        first["y"].as_f64().expect("y"),
    );
    // Inside the rospy robot's room (or its doorway), not at the robot.
    assert!(
        x.is_finite() && y.is_finite() && x.hypot(y) > 0.3,
        "{first}"
    );
    let recs = records(&run);
    assert_eq!(recs.len(), 1);
    // No sim: trajectory and decisions only, no distance measures.
    assert!(recs[0]["sr"].is_null());
    assert!(text.contains("0 scored"), "{text}");
}

#[test]
fn scan_dropouts_are_held_through_then_reported_by_topic() {
    let Some(core) = roscore() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    // A 3 s dropout at each episode start: the robot holds and goes on.
    let (run, _, _) = over_ros(&core, dir.path(), 2, &["--fault-scan-dropout-s", "3"], &[]);
    let recs = records(&run);
    assert_eq!(recs.len(), 2);
    assert!(recs.iter().all(|r| stat(r, "robot_sensor_waits") >= 1.0));
    assert!(recs.iter().all(|r| r["sr"].is_number()));
    // A dropout longer than the robot waits: a clear error naming the topic, the episode
    // recorded as it stood.
    let sub = dir.path().join("long");
    std::fs::create_dir_all(&sub).expect("mkdir");
    let sim = spawn(
        &[
            "robot-sim",
            "--split",
            "val_unseen",
            "--limit",
            "1",
            "--fault-scan-dropout-s",
            "60",
            "--episode-timeout-s",
            "20",
        ],
        &core.uri(),
    );
    let run = sub.join("robot");
    let out = bin()
        .args(["robot", "--out"])
        .arg(&run)
        .args([
            "--limit",
            "1",
            "--sensor-timeout-s",
            "2",
            "--ros-master",
            &core.uri(),
        ])
        .output()
        .expect("robot");
    let _ = wait_ok(sim, "robot-sim");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/scan"), "{err}");
    assert_eq!(
        records(&run).len(),
        1,
        "the episode is recorded as it stood"
    );
}

#[test]
fn malformed_sensor_messages_are_dropped_counted_and_the_run_goes_on() {
    let Some(core) = roscore() else { return };
    if !rospy_ready(&[
        ("rospy", "python3-rospy"),
        ("sensor_msgs.msg", "python3-sensor-msgs"),
    ]) {
        return;
    }
    let n = 3;
    let clean_dir = tempfile::tempdir().expect("tempdir");
    let (clean, _, _) = over_ros(&core, clean_dir.path(), n, &[], &[]);
    // The same episodes with a glitching driver beside the sim's valid readings.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/ros/inject_malformed.py");
    let injector = Command::new("/usr/bin/python3")
        .arg(&script)
        .arg("20")
        .env("ROS_MASTER_URI", core.uri())
        .env("ROS_HOME", core.home.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the glitching driver");
    let dir = tempfile::tempdir().expect("tempdir");
    let (run, _, robot_out) = over_ros(&core, dir.path(), n, &[], &[]);
    let injector = helper_end(
        "the glitching driver (tests/ros/inject_malformed.py)",
        injector,
    );
    assert!(injector.contains("was still running"), "{injector}");
    let (a, b) = (records(&clean), records(&run));
    assert_eq!(b.len(), n, "every planned episode completes: {robot_out}");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x["episode_id"], y["episode_id"]);
        assert_eq!(x["sr"], y["sr"], "episode {}", y["episode_id"]);
        assert_eq!(stat(y, "robot_episode_errors"), 0.0, "{y}");
    }
    assert_eq!(metric(&summary(&clean), "sr"), metric(&summary(&run), "sr"));
    let scans: f64 = b.iter().map(|r| stat(r, "robot_scan_invalid")).sum();
    let images: f64 = b.iter().map(|r| stat(r, "robot_image_invalid")).sum();
    assert!(
        scans >= 1.0 && images >= 1.0,
        "dropped {scans} scans, {images} images"
    );
    assert!(a.iter().all(|r| stat(r, "robot_scan_invalid") == 0.0));
}

#[test]
fn aborted_goals_are_counted_and_the_agent_decides_again() {
    let Some(core) = roscore() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let (run, sim_out, _) = over_ros(&core, dir.path(), 3, &["--fault-abort-every", "2"], &[]);
    let recs = records(&run);
    assert_eq!(recs.len(), 3);
    let aborted: f64 = recs.iter().map(|r| stat(r, "robot_goals_aborted")).sum();
    let sent: f64 = recs.iter().map(|r| stat(r, "robot_goals_sent")).sum();
    assert!(aborted >= 1.0, "{recs:?}");
    // After an abort the agent sent further goals in the same episode.
    assert!(recs.iter().any(|r| stat(r, "robot_goals_aborted") >= 1.0
        && stat(r, "robot_goals_sent") > stat(r, "robot_goals_aborted")));
    assert!(sim_out.contains("aborted"), "{sim_out}");
    assert!(sent > aborted);
}

#[test]
fn both_sides_register_again_after_a_roscore_restart() {
    let Some(mut core) = roscore() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let master = core.uri();
    // A 10 s scan dropout at each episode start keeps the first episode going while the
    // master restarts under both nodes.
    let sim = spawn(
        &[
            "robot-sim",
            "--split",
            "val_unseen",
            "--limit",
            "2",
            "--fault-scan-dropout-s",
            "10",
        ],
        &master,
    );
    let run = dir.path().join("robot");
    let run_s = run.to_string_lossy().to_string();
    let robot = spawn(
        &[
            "robot",
            "--out",
            &run_s,
            "--limit",
            "2",
            "--sensor-timeout-s",
            "40",
        ],
        &master,
    );
    wait_connected(&run);
    std::thread::sleep(Duration::from_secs(2));
    core.stop();
    std::thread::sleep(Duration::from_secs(2));
    core.start();
    let _ = wait_ok(robot, "clash robot");
    let sim_out = wait_ok(sim, "clash robot-sim");
    let recs = records(&run);
    assert_eq!(recs.len(), 2);
    let reconnects: f64 = recs
        .iter()
        .map(|r| stat(r, "robot_master_reconnects"))
        .sum();
    assert!(reconnects >= 1.0, "{recs:?}");
    assert!(!sim_out.contains(" 0 master reconnects"), "{sim_out}");
}

#[test]
fn an_unreachable_master_is_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let master = format!("http://localhost:{port}");
    let run = dir.path().join("r").to_string_lossy().into_owned();
    for args in [
        vec!["robot", "--out", &run, "--limit", "1"],
        vec!["robot-sim", "--split", "val_unseen", "--limit", "1"],
    ] {
        let out = bin()
            .args(&args)
            .args(["--ros-master", &master])
            .output()
            .expect("run");
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&master) && err.contains("cannot reach the ROS master"),
            "{err}"
        );
    }
}

#[test]
fn ctrl_c_writes_what_was_recorded_and_exits_130() {
    let Some(core) = roscore() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    // No scan for a minute: the robot holds in its first episode until interrupted.
    let sim = spawn(
        &[
            "robot-sim",
            "--split",
            "val_unseen",
            "--limit",
            "1",
            "--fault-scan-dropout-s",
            "60",
            "--episode-timeout-s",
            "30",
        ],
        &core.uri(),
    );
    let run = dir.path().join("robot");
    let robot = bin()
        .args(["robot", "--out"])
        .arg(&run)
        .args([
            "--limit",
            "1",
            "--sensor-timeout-s",
            "60",
            "--ros-master",
            &core.uri(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("robot");
    wait_connected(&run);
    std::thread::sleep(Duration::from_secs(3));
    let _ = Command::new("kill")
        .args(["-s", "INT", &robot.id().to_string()])
        .status();
    let out = robot.wait_with_output().expect("robot exits");
    let _ = wait_ok(sim, "robot-sim");
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recs = records(&run);
    assert_eq!(recs.len(), 1, "the interrupted episode is written");
    assert_eq!(stat(&recs[0], "robot_interrupted"), 1.0);
    assert!(run.join("summary.json").exists());
}
