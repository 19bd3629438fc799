//! `clash gen --style reverie`: byte-identical per seed, scenes disjoint between splits as
//! for R2R, `clash data check` validating the object fields, and `clash eval` running the
//! planner agents on it with the summary fields of an R2R run.

mod common;

use common::{bin, ok};
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::Path;

const SMALL: &str = r#"{
  "scene_sets": [["train", 2], ["val_unseen", 1], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 3, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 1, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 3, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 1, "hide_goals": true}
  ]
}"#;

fn gen(root: &Path, out: &str, style: &str) -> std::path::PathBuf {
    let cfg = root.join("small.json");
    std::fs::write(&cfg, SMALL).expect("config");
    let dir = root.join(out);
    ok(bin()
        .args(["gen", "--seed", "5", "--style", style, "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("gen"));
    dir
}

fn episodes(dir: &Path, split: &str) -> Vec<Value> {
    let f = std::fs::File::open(dir.join(format!("{split}/{split}.json.gz"))).expect("split");
    let v: Value = serde_json::from_reader(flate2::read::GzDecoder::new(f)).expect("gzip json");
    v["episodes"].as_array().expect("episodes").clone()
}

/// `clash eval` of the first `limit` val_unseen episodes into `out`; its summary.json.
fn eval_summary(
    data: &Path,
    agent: &str,
    limit: usize,
    planner: Option<&Path>,
    out: &Path,
) -> Value {
    let mut c = bin();
    c.args(["eval", "--split", "val_unseen", "--agent", agent])
        .args(["--limit", &limit.to_string()]);
    if let Some(p) = planner {
        c.arg("--checkpoint").arg(p);
    }
    ok(c.arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out)
        .output()
        .expect("eval"));
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
        .expect("json")
}

#[test]
fn reverie_style_data_generates_checks_and_evaluates() {
    let tmp = tempfile::tempdir().expect("tmp");
    let a = gen(tmp.path(), "a", "reverie");
    let b = gen(tmp.path(), "b", "reverie");
    for split in ["train", "val_seen", "val_unseen", "test"] {
        for f in [
            format!("{split}/{split}.json.gz"),
            format!("{split}/{split}_gt.json.gz"),
        ] {
            assert_eq!(
                std::fs::read(a.join(&f)).expect("a"),
                std::fs::read(b.join(&f)).expect("b"),
                "{f} differs between two runs with the same seed"
            );
        }
    }
    // The object fields, on every episode; instructions name the category, not a route.
    let val = episodes(&a, "val_unseen");
    assert!(!val.is_empty());
    for e in &val {
        let cat = e["object_category"].as_str().expect("object_category");
        assert!(e["objId"].as_u64().is_some(), "{e}");
        assert_eq!(
            e["object_position"].as_array().map(Vec::len),
            Some(3),
            "{e}"
        );
        let text = e["instruction"]["instruction_text"].as_str().expect("text");
        assert!(text.contains(cat), "{text}");
        assert!(
            !text.contains("turn left") && !text.contains("turn right"),
            "{text}"
        );
    }
    // Scenes stay disjoint: val_unseen's are not train's (val_seen shares train's).
    let scenes = |split: &str| -> BTreeSet<String> {
        episodes(&a, split)
            .iter()
            .map(|e| e["scene_id"].as_str().expect("scene").to_string())
            .collect()
    };
    assert!(scenes("train").is_disjoint(&scenes("val_unseen")));
    assert!(scenes("val_seen").is_subset(&scenes("train")));
    // data check reads it, and names a broken object field.
    let out = ok(bin()
        .args(["data", "check"])
        .arg(a.join("val_unseen/val_unseen.json.gz"))
        .output()
        .expect("check"));
    assert!(out.contains(&format!("episodes: {}", val.len())), "{out}");
    let f = std::fs::File::open(a.join("val_unseen/val_unseen.json.gz")).expect("split");
    let mut whole: Value = serde_json::from_reader(flate2::read::GzDecoder::new(f)).expect("json");
    whole["episodes"][0]
        .as_object_mut()
        .expect("episode")
        .remove("object_category");
    let broken = tmp.path().join("broken.json");
    std::fs::write(&broken, serde_json::to_string(&whole).expect("json")).expect("write");
    let out = bin()
        .args(["data", "check"])
        .arg(&broken)
        .output()
        .expect("check");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("broken.json") && err.contains("object_category"),
        "{err}"
    );

    // eval runs the planner agents on it, with the summary fields of an R2R run.
    let r2r = gen(tmp.path(), "r2r", "r2r");
    let summary = |data: &Path, agent: &str| -> Value {
        let run = tmp
            .path()
            .join(format!("run-{agent}-{}", data.display().to_string().len()));
        eval_summary(data, agent, 2, None, &run)
    };
    let keys = |v: &Value| -> BTreeSet<String> {
        v.as_object().expect("object").keys().cloned().collect()
    };
    let base = keys(&summary(&r2r, "rsmp"));
    for agent in ["rsmp", "clash"] {
        let s = summary(&a, agent);
        assert_eq!(s["episodes"], 2, "{s}");
        let k = keys(&s);
        assert!(
            base.is_subset(&k),
            "{agent} lacks {:?}",
            base.difference(&k).collect::<Vec<_>>()
        );
    }
}

/// `clash train rsmp --init`: the starting planner's fixed parts are copied, its weights start
/// the optimisation (and move), and the result loads and runs.
#[test]
fn train_rsmp_init_fine_tunes_the_shipped_planner() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = gen(tmp.path(), "data", "reverie");
    let init = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let out = tmp.path().join("ft");
    let stdout = ok(bin()
        .args([
            "train",
            "rsmp",
            "--rounds",
            "1",
            "--episodes-per-round",
            "2",
        ])
        .args([
            "--steps-per-round",
            "3",
            "--warmup-steps",
            "1",
            "--eval-episodes",
            "1",
        ])
        .args([
            "--calibration-scenes",
            "0",
            "--checkpoint-every",
            "3",
            "--init",
        ])
        .arg(&init)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("train"));
    assert!(stdout.contains("fine-tuning from"), "{stdout}");
    for f in [
        "cnn.safetensors",
        "dictionaries.safetensors",
        "text/model.safetensors",
    ] {
        assert_eq!(
            std::fs::read(init.join(f)).expect("init"),
            std::fs::read(out.join(f)).expect("out"),
            "{f} is not the starting planner's"
        );
    }
    assert_ne!(
        std::fs::read(init.join("rsmp.safetensors")).expect("init"),
        std::fs::read(out.join("rsmp.safetensors")).expect("out"),
        "the weights did not move"
    );
    let cfg: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).expect("config"))
            .expect("json");
    assert!(cfg["provenance"]["command"]
        .as_str()
        .is_some_and(|c| c.contains("--init")));
    let s = eval_summary(&data, "rsmp", 1, Some(&out), &tmp.path().join("run"));
    assert_eq!(s["episodes"], 1);
    // A starting folder that is not a planner is named.
    let bad = bin()
        .args([
            "train",
            "rsmp",
            "--rounds",
            "1",
            "--calibration-scenes",
            "0",
            "--init",
        ])
        .arg(tmp.path().join("nowhere"))
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(tmp.path().join("ft2"))
        .output()
        .expect("train");
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("nowhere"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
}
