//! The learned point-goal controller from the command line: `clash train ddppo` (and its
//! resume), `clash eval-pointnav` (the contract fields), `clash eval --controller ddppo`.

use serde_json::Value;
use std::path::Path;

mod common;
use common::{bin, generate, ok};

const SMALL: &str = r#"{
  "scene_sets": [["train", 2], ["val_unseen", 2], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 1, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 2, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 1, "hide_goals": true}
  ]
}"#;

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("json")
}

#[test]
fn train_ddppo_resumes_and_its_checkpoint_drives_eval_pointnav_and_eval() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = generate(tmp.path(), SMALL, 5);
    let ckpt = tmp.path().join("ddppo");
    let train = |updates: &str, resume: bool| {
        let mut c = bin();
        c.args(["train", "ddppo", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(&ckpt)
            .args(["--updates", updates, "--envs", "4", "--rollout-steps", "8"]);
        if resume {
            c.arg("--resume");
        }
        ok(c.output().expect("run"))
    };
    train("2", false);
    for f in [
        "config.json",
        "model.safetensors",
        "train_state.json",
        "train_log.jsonl",
    ] {
        assert!(ckpt.join(f).is_file(), "{f} missing");
    }
    let printed = train("3", true);
    assert!(
        printed.contains("resuming") && printed.contains("update 2"),
        "{printed}"
    );
    let state = read_json(&ckpt.join("train_state.json"));
    assert_eq!(state["updates_done"], 3);
    assert_eq!(state["frames"], 3 * 4 * 8);
    let cfg = read_json(&ckpt.join("config.json"));
    assert!(cfg["provenance"]["command"]
        .as_str()
        .expect("command")
        .starts_with("clash train ddppo"));

    let pointnav = |extra: &[&str]| {
        bin()
            .args(["eval-pointnav", "--data"])
            .arg(&data)
            .args(["--split", "val_unseen", "--limit", "6", "--checkpoint"])
            .arg(&ckpt)
            .args(extra)
            .output()
            .expect("run")
    };
    let v: Value = serde_json::from_str(&ok(pointnav(&[
        "--json",
        "--controllers",
        "tryout,slide,map,ddppo",
    ])))
    .expect("json");
    assert_eq!(v["controller"], "ddppo");
    assert_eq!(v["goals"], 6);
    for k in ["success", "spl", "collisions", "steps"] {
        let x = v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
        assert!(x >= 0.0, "{k}");
    }
    assert_eq!(v["all"].as_array().expect("all").len(), 4);
    // The same goals for every controller, and the chosen one is reported.
    let t: Value =
        serde_json::from_str(&ok(pointnav(&["--json", "--controller", "tryout"]))).expect("json");
    assert_eq!(t["controller"], "tryout");
    assert_eq!(t["all"].as_array().expect("all").len(), 1);
    assert_eq!(t["goals"], 6);
    assert!(t["success"].as_f64().expect("success") > 0.0, "{t}");
    let table = ok(pointnav(&["--controllers", "tryout,map"]));
    assert!(
        table.contains("| tryout |") && table.contains("| map |") && table.contains("| ddppo |"),
        "{table}"
    );

    // The hierarchical agent with the learned controller, its checkpoint in run.json.
    let run = tmp.path().join("run");
    ok(bin()
        .args(["eval", "--data"])
        .arg(&data)
        .args([
            "--split",
            "val_unseen",
            "--agent",
            "oracle-hier",
            "--controller",
            "ddppo",
            "--limit",
            "2",
            "--controller-checkpoint",
        ])
        .arg(&ckpt)
        .arg("--out")
        .arg(&run)
        .output()
        .expect("run"));
    let manifest = read_json(&run.join("run.json"));
    assert_eq!(manifest["options"]["controller"], "ddppo");
    assert!(manifest["options"]["controller_checkpoint"]
        .as_str()
        .expect("checkpoint")
        .ends_with("ddppo"));

    // A missing checkpoint fails before any goal, saying how to get one.
    let out = bin()
        .args(["eval-pointnav", "--data"])
        .arg(&data)
        .args(["--split", "val_unseen", "--limit", "2"])
        .args(["--checkpoint", "/nonexistent/ddppo"])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/ddppo") && err.contains("clash train ddppo"),
        "{err}"
    );
    // Numeric flags are checked when parsed.
    let out = pointnav(&["--success-radius", "0"]);
    assert!(!out.status.success());
    let out = pointnav(&["--min-distance", "3", "--max-distance", "1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--min-distance"));
}
