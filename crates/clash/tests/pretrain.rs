//! `clash train rsmp --stage pretrain` on a `clash gen --augment` corpus, then `--stage
//! finetune --init` from it with `--keep-best`: the stages' contracts as a user runs them.

mod common;

use common::{bin, copy_dir, generate, ok, weights};
use serde_json::Value;
use std::path::{Path, PathBuf};

const TINY: &str = r#"{
  "scene_sets": [["train", 2], ["val_unseen", 1], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 3, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 1, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 1, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 1, "hide_goals": true}
  ]
}"#;

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("json")
}

/// A fresh output folder with the shipped planner's fixed parts (text encoder, view CNN,
/// dictionaries), as the README's training commands start.
fn out_with_parts(root: &Path, name: &str) -> PathBuf {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let out = root.join(name);
    copy_dir(&shipped.join("text"), &out.join("text"));
    for f in ["cnn.safetensors", "dictionaries.safetensors"] {
        std::fs::copy(shipped.join(f), out.join(f)).expect("copy");
    }
    out
}

fn pretrain(data: &Path, augment: &Path, out: &Path) -> String {
    ok(bin()
        .args(["train", "rsmp", "--stage", "pretrain", "--augment"])
        .arg(augment)
        .args(["--rounds", "3", "--steps-per-round", "40", "--batch", "8"])
        .args([
            "--warmup-steps",
            "4",
            "--lr",
            "1e-3",
            "--max-decisions",
            "4",
        ])
        .args(["--eval-episodes", "0", "--calibration-scenes", "0"])
        .arg("--data")
        .arg(data)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run"))
}

#[test]
fn pretraining_on_generated_houses_then_finetuning_the_best_round() {
    let tmp = tempfile::tempdir().expect("tmp");
    let root = tmp.path();
    let data = generate(root, TINY, 4);
    let augment = root.join("augment");
    ok(bin()
        .args([
            "gen",
            "--augment",
            "--scenes",
            "2",
            "--paths-per-scene",
            "2",
            "--out",
        ])
        .arg(&augment)
        .output()
        .expect("gen"));
    assert!(augment.join("augment/augment.json.gz").is_file());

    // Pretraining: both sources rolled out once, the SAP losses fall.
    let out = out_with_parts(root, "pre");
    let report = pretrain(&data, &augment, &out);
    assert!(
        report.contains("of 6 paths (18 instructions; 6 paths rolled out now")
            && report.contains("of 4 paths (12 instructions; 4 paths rolled out now"),
        "{report}"
    );
    let state = read_json(&out.join("state.json"));
    let history = state["history"].as_array().expect("history");
    assert_eq!(history.len(), 3, "{state}");
    let fused = |k: usize| history[k]["loss"][0].as_f64().expect("fused loss");
    assert!(
        fused(2) < 0.8 * fused(0),
        "the SAP loss did not fall: {} → {}",
        fused(0),
        fused(2)
    );
    let cfg = read_json(&out.join("config.json"));
    assert_eq!(cfg["provenance"]["stage"], "pretrain");
    // The recorded command reproduces the stage, corpus included.
    let command = cfg["provenance"]["command"].as_str().expect("command");
    let corpus = format!("--stage pretrain --augment {}", augment.display());
    assert!(command.contains(&corpus), "{command}");
    // A second run reads every sample from the cache.
    let again = pretrain(&data, &augment, &out_with_parts(root, "pre2"));
    assert_eq!(
        again.matches("0 paths rolled out now").count(),
        2,
        "{again}"
    );

    // Stages and their flags.
    let fails = |args: &[&str], want: &str| {
        let o = bin()
            .args(["train", "rsmp"])
            .args(args)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(root.join("bad"))
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!o.status.success() && err.contains(want), "{args:?}: {err}");
    };
    fails(&["--stage", "finetune"], "needs --init");
    fails(
        &["--stage", "pretrain", "--init", "x"],
        "--init belongs to --stage finetune",
    );
    fails(&["--augment", "x"], "belong to --stage pretrain");

    // Fine-tuning from the pretrained planner, keeping the best round on held-out houses.
    let fine = root.join("fine");
    let report = ok(bin()
        .args(["train", "rsmp", "--stage", "finetune", "--init"])
        .arg(&out)
        .args([
            "--rounds",
            "2",
            "--episodes-per-round",
            "3",
            "--steps-per-round",
            "3",
        ])
        .args([
            "--warmup-steps",
            "1",
            "--batch",
            "4",
            "--max-decisions",
            "4",
        ])
        .args([
            "--keep-best",
            "--select-scenes",
            "1",
            "--select-episodes",
            "3",
        ])
        .args(["--eval-episodes", "0", "--calibration-scenes", "0"])
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&fine)
        .output()
        .expect("finetune"));
    assert!(report.contains("fine-tuning from"), "{report}");
    assert_eq!(report.matches("selection SR").count(), 2, "{report}");
    let cfg = read_json(&fine.join("config.json"));
    let prov = &cfg["provenance"];
    let held: Vec<&str> = prov["selection_scenes"]
        .as_array()
        .expect("selection scenes")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert_eq!(held.len(), 1, "{prov}");
    let best = &prov["selected"];
    let round = best["round"].as_u64().expect("selected round");
    assert!(report.contains(&format!("kept round {round}")), "{report}");
    let history = read_json(&fine.join("state.json"))["history"].clone();
    let srs: Vec<f64> = (0..2)
        .map(|k| history[k]["select_sr"].as_f64().expect("select_sr"))
        .collect();
    assert_eq!(best["sr"].as_f64(), Some(srs[round as usize]));
    assert!(srs.iter().all(|&s| s <= srs[round as usize]), "{srs:?}");
    // The shipped weights are the kept round's; the last round's stay beside them.
    let last = weights(&fine.join("last-rsmp.safetensors"));
    let kept = weights(&fine.join("rsmp.safetensors"));
    assert_eq!(kept, weights(&fine.join("best-rsmp.safetensors")));
    assert_eq!(last == kept, round == 1);
    ok(bin()
        .args([
            "eval",
            "--split",
            "val_unseen",
            "--agent",
            "rsmp",
            "--limit",
            "1",
        ])
        .arg("--checkpoint")
        .arg(&fine)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(root.join("eval"))
        .output()
        .expect("eval"));
}

/// CLASH's split text back-door from the command line: refused without its gate or without
/// GOAT's dictionary; trained, its network has the landmark attention, its dictionaries the
/// landmark mask, and it loads and navigates.
#[test]
fn the_split_text_back_door_trains_and_evaluates() {
    let tmp = tempfile::tempdir().expect("tmp");
    let root = tmp.path();
    let data = generate(root, TINY, 4);
    let train = |extra: &[&str], out: &Path| {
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
                "3",
                "--warmup-steps",
                "1",
                "--batch",
                "4",
            ])
            .args(["--max-decisions", "4", "--eval-episodes", "0"])
            .args(["--calibration-scenes", "0"])
            .args(extra)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(out)
            .output()
            .expect("run")
    };
    for (extra, want) in [
        (&["--split-text-backdoor"][..], "--gated-causal"),
        (
            &["--gated-causal", "--split-text-backdoor"][..],
            "add --text-dicts contextual",
        ),
    ] {
        let o = train(extra, &out_with_parts(root, "refused"));
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(
            !o.status.success() && err.contains(want),
            "{extra:?}: {err}"
        );
    }
    let out = out_with_parts(root, "split");
    ok(train(
        &[
            "--gated-causal",
            "--split-text-backdoor",
            "--text-dicts",
            "contextual",
        ],
        &out,
    ));
    let cfg = read_json(&out.join("config.json"));
    assert_eq!(cfg["rsmp"]["causal"]["split_text_backdoor"], true, "{cfg}");
    let command = cfg["provenance"]["command"].as_str().expect("command");
    assert!(command.contains("--split-text-backdoor"), "{command}");
    let net = weights(&out.join("rsmp.safetensors"));
    assert!(
        net.keys().any(|k| k.starts_with("text_backdoor_landmark.")),
        "no landmark attention among {:?}",
        net.keys().take(5).collect::<Vec<_>>()
    );
    let dicts = weights(&out.join("dictionaries.safetensors"));
    let kinds = &dicts["text_backdoor_is_landmark"];
    assert!(
        kinds.contains(&0.0) && kinds.contains(&1.0),
        "both kinds of rows: {kinds:?}"
    );
    ok(bin()
        .args([
            "eval",
            "--split",
            "val_unseen",
            "--agent",
            "rsmp",
            "--limit",
            "1",
        ])
        .arg("--checkpoint")
        .arg(&out)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(root.join("eval-split"))
        .output()
        .expect("eval"));
}

/// A fine-tuning run's first sampled rollouts (round 0 of `--schedule pretrained`) act with
/// the `--init` planner's own dictionaries: two starts that differ only in their
/// dictionaries roll out differently, and the same start twice rolls out the same.
#[test]
fn the_first_sampled_rollouts_use_the_init_planners_dictionaries() {
    let tmp = tempfile::tempdir().expect("tmp");
    let root = tmp.path();
    let data = generate(root, TINY, 4);
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let other = root.join("other-dicts");
    copy_dir(&shipped, &other);
    // The same planner with other dictionaries: every row scaled and shifted.
    let dicts_path = other.join("dictionaries.safetensors");
    let mut d = candle_core::safetensors::load(&dicts_path, &candle_core::Device::Cpu)
        .expect("dictionaries");
    for name in [
        "text_backdoor",
        "text_frontdoor",
        "view_frontdoor",
        "node_frontdoor",
    ] {
        let t = d[name].to_dtype(candle_core::DType::F32).expect("f32");
        let t = t.affine(-8.0, 1.5).expect("affine");
        d.insert(name.to_string(), t);
    }
    candle_core::safetensors::save(&d, &dicts_path).expect("save");
    let round0 = |init: &Path, name: &str| {
        let out = root.join(name);
        ok(bin()
            .args(["train", "rsmp", "--stage", "finetune", "--init"])
            .arg(init)
            .args(["--schedule", "pretrained", "--sample-ratio", "0.01"])
            .args(["--rounds", "1", "--episodes-per-round", "6"])
            .args([
                "--steps-per-round",
                "1",
                "--warmup-steps",
                "1",
                "--batch",
                "4",
            ])
            .args(["--max-decisions", "5", "--eval-episodes", "0"])
            .args(["--calibration-scenes", "0", "--keep-rollouts"])
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("finetune"));
        let sampled = out.join("rollouts/round-000-1.samples");
        std::fs::read(&sampled).unwrap_or_else(|e| panic!("{}: {e}", sampled.display()))
    };
    let a = round0(&shipped, "a");
    assert_eq!(
        a,
        round0(&shipped, "a-again"),
        "the same start rolled out differently"
    );
    assert_ne!(
        a,
        round0(&other, "b"),
        "other dictionaries, the same sampled rollouts: round 0 did not use the planner's"
    );
}
