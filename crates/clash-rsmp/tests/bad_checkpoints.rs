//! Checkpoints that must not load, and planner output that must not be used: NaN weights,
//! configs that cannot run (wrong view count, dropout outside [0, 1), zero lengths), and
//! non-finite probabilities at run time. Each is an error naming the file or the folder.

use clash_rsmp::sample::{heading_weights, CandSlot, NodeSlot, PlanSlot};
use clash_rsmp::{DecisionSample, Planner};
use std::path::{Path, PathBuf};

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny")
}

/// A copy of the shipped checkpoint (text encoder included) to break.
fn copy_shipped(dst: &Path) {
    fn copy_dir(src: &Path, dst: &Path) {
        std::fs::create_dir_all(dst).expect("mkdir");
        for e in std::fs::read_dir(src).expect("read_dir") {
            let e = e.expect("entry");
            let to = dst.join(e.file_name());
            if e.path().is_dir() {
                copy_dir(&e.path(), &to);
            } else {
                std::fs::copy(e.path(), &to).expect("copy");
            }
        }
    }
    copy_dir(&shipped(), dst);
}

fn load_err(dir: &Path) -> String {
    match Planner::load(dir) {
        Ok(_) => panic!("{} loaded", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_checkpoint_with_nan_weights_is_refused_naming_the_tensor() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().join("ckpt");
    copy_shipped(&dir);
    let path = dir.join("rsmp.safetensors");
    let mut tensors =
        candle_core::safetensors::load(&path, &candle_core::Device::Cpu).expect("tensors");
    let name = tensors.keys().min().cloned().expect("a tensor");
    let t = &tensors[&name];
    let nan = (t.ones_like().expect("ones") * f64::NAN).expect("nan");
    tensors.insert(name.clone(), nan);
    candle_core::safetensors::save(&tensors, &path).expect("save");
    let e = load_err(&dir);
    assert!(e.contains("rsmp.safetensors"), "{e}");
    assert!(e.contains(&name), "{e}");
    assert!(e.contains("NaN"), "{e}");
}

#[test]
fn configs_that_cannot_run_are_refused_at_load() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().join("ckpt");
    copy_shipped(&dir);
    let cfg_path = dir.join("config.json");
    let clean: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cfg_path).expect("config")).expect("json");
    for (field, value, says) in [
        ("views", serde_json::json!(8), "views 8"),
        ("dropout", serde_json::json!(1.5), "dropout 1.5"),
        (
            "feature_dropout",
            serde_json::json!(-0.1),
            "feature_dropout",
        ),
        ("max_text_len", serde_json::json!(0), "max_text_len"),
        ("max_steps", serde_json::json!(0), "max_steps"),
    ] {
        let mut cfg = clean.clone();
        cfg["rsmp"][field] = value;
        std::fs::write(&cfg_path, cfg.to_string()).expect("write");
        let e = load_err(&dir);
        assert!(e.contains("config.json"), "{field}: {e}");
        assert!(e.contains(says), "{field}: {e}");
    }
    std::fs::write(&cfg_path, clean.to_string()).expect("write");
    Planner::load(&dir).expect("the clean config loads again");
}

/// One decision step at the planner's own sizes, with the given view features.
fn step(p: &Planner, view: f32) -> DecisionSample {
    let c = &p.config.rsmp;
    DecisionSample {
        text: p.encode_text("walk past the sofa and stop").expect("text"),
        views: vec![view; c.views * c.view_dim],
        cands: vec![CandSlot {
            interp: heading_weights(0.5, c.views),
            pos: [0.5, 0.8, 0.6, 0.5, 0.8, 0.0, 1.0, 0.1, 0.2, 0.1],
            node: Some(1),
            back: false,
        }],
        nodes: vec![
            NodeSlot {
                feature: vec![view; c.view_dim],
                ghost: false,
                step: 1,
                pos: [0.1; 7],
            },
            NodeSlot {
                feature: vec![view; c.view_dim],
                ghost: true,
                step: 0,
                pos: [0.2; 7],
            },
        ],
        pair_dist: vec![0.0, 1.0, 2.0, 1.0, 0.0, 1.0, 2.0, 1.0, 0.0],
        slot_ids: vec![
            PlanSlot::Stop,
            PlanSlot::Visited("0".into()),
            PlanSlot::Ghost(clash_core::GhostId::nth(0)),
        ],
        start_pos: [0.0, 1.0, 0.0, 1.0, 0.1, 0.1, 0.2],
        label: None,
        weight: 1.0,
    }
}

#[test]
fn non_finite_probabilities_are_an_error_naming_the_checkpoint() {
    let p = Planner::load(&shipped()).expect("shipped planner");
    let ok = p.probabilities(&step(&p, 0.3)).expect("finite inputs");
    assert!((ok.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{ok:?}");
    let e = p
        .probabilities(&step(&p, f32::NAN))
        .expect_err("NaN features must not give probabilities");
    let text = e.to_string();
    assert!(text.contains("rsmp-tiny"), "{text}");
    assert!(text.contains("non-finite"), "{text}");
}
