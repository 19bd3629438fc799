//! Reading the real R2R-CE files and rejecting malformed ones.

use clash_data::{read_gt, read_split, DataError};
use flate2::write::GzEncoder;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A sample of the real R2R-CE release committed with the tests: the first 5 episodes of
/// val_unseen with their ground-truth paths, and the first 3 of test (no goals), each file
/// in the release's own layout (its `instruction_vocab` included).
fn sample(split: &str, file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/r2r-ce-sample")
        .join(split)
        .join(file)
}

/// The full release (`R2R_VLNCE_v1-2_preprocessed`) from `$CLASH_R2R_DIR`; `None` (the
/// test prints "skipped") when it is not set. `.ci/run` sets it, so there the full-count
/// checks always run.
fn full_release() -> Option<PathBuf> {
    match std::env::var_os("CLASH_R2R_DIR") {
        Some(d) => Some(PathBuf::from(d)),
        None => {
            eprintln!("skipped: set CLASH_R2R_DIR to the R2R_VLNCE_v1-2_preprocessed folder to check the full splits");
            None
        }
    }
}

fn real(dir: &Path, split: &str, file: &str) -> PathBuf {
    let p = dir.join(split).join(file);
    assert!(
        p.is_file(),
        "real R2R-CE file {} is missing (CLASH_R2R_DIR must be the R2R_VLNCE_v1-2_preprocessed folder)",
        p.display()
    );
    p
}

#[test]
fn real_splits_load_with_their_true_counts() {
    let Some(dir) = full_release() else {
        return;
    };
    for (split, n, scenes) in [
        ("train", 10819, 61),
        ("val_seen", 778, 53),
        ("val_unseen", 1839, 11),
        ("test", 3408, 18),
    ] {
        let s = read_split(&real(&dir, split, &format!("{split}.json.gz")))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.episodes.len(), n, "{split}");
        let sc: std::collections::BTreeSet<_> =
            s.episodes.iter().map(|e| e.scene_id.clone()).collect();
        assert_eq!(sc.len(), scenes, "{split} scenes");
        assert_eq!(
            s.instruction_vocab.num_vocab,
            s.instruction_vocab.itos.len()
        );
        let with_goals = s.episodes.iter().filter(|e| !e.goals.is_empty()).count();
        assert_eq!(with_goals, if split == "test" { 0 } else { n });
    }
    let gt = read_gt(&real(&dir, "val_unseen", "val_unseen_gt.json.gz"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(gt.len(), 1839);
    let g = &gt["1"];
    assert_eq!(g.locations.len(), g.forward_steps + 1);
    assert_eq!(g.actions.last(), Some(&0));
}

#[test]
fn sample_of_the_real_files_reads_in_the_release_layout() {
    let s =
        read_split(&sample("val_unseen", "val_unseen.json.gz")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.episodes.len(), 5);
    assert_eq!(
        s.instruction_vocab.num_vocab,
        s.instruction_vocab.itos.len()
    );
    assert!(s.episodes.iter().all(|e| !e.goals.is_empty()));
    let gt =
        read_gt(&sample("val_unseen", "val_unseen_gt.json.gz")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(gt.len(), 5);
    for e in &s.episodes {
        let g = &gt[&e.episode_id.to_string()];
        assert_eq!(g.locations.len(), g.forward_steps + 1);
        assert_eq!(g.actions.last(), Some(&0));
    }
    // Test splits hide the goals.
    let t = read_split(&sample("test", "test.json.gz")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.episodes.len(), 3);
    assert!(t.episodes.iter().all(|e| e.goals.is_empty()));
}

#[test]
fn real_episode_fields_round_trip() {
    let s =
        read_split(&sample("val_unseen", "val_unseen.json.gz")).unwrap_or_else(|e| panic!("{e}"));
    let e = &s.episodes[0];
    assert_eq!(e.episode_id, 1);
    assert_eq!(e.scene_id, "mp3d/zsNo4HB9uLZ/zsNo4HB9uLZ.glb");
    assert!(
        (e.info.as_ref().map(|i| i.geodesic_distance).unwrap_or(0.0) - 7.9608235359191895).abs()
            < 1e-12
    );
    assert_eq!(e.instruction.instruction_tokens.len(), 200);
    let v = serde_json::to_value(e).expect("serialise");
    let back: clash_core::Episode = serde_json::from_value(v).expect("parse");
    assert_eq!(&back, e);
}

fn gz(path: &Path, text: &str) {
    let mut enc = GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(text.as_bytes()).expect("gz");
    std::fs::write(path, enc.finish().expect("gz")).expect("write");
}

const VOCAB: &str = r#"{"word_list":["<pad>","<unk>"],"word2idx_dict":{"<pad>":0,"<unk>":1},"stoi":{"<pad>":0,"<unk>":1},"itos":["<pad>","<unk>"],"num_vocab":2,"UNK_INDEX":1,"PAD_INDEX":0}"#;

fn episode(extra: &str) -> String {
    format!(
        r#"{{"episode_id": 7, "trajectory_id": 1, "scene_id": "clash/a/a.json", "start_position": [0, 0, 0], "start_rotation": [0, 0, 0, 1], "info": {{"geodesic_distance": 5.0}}, "goals": [{{"position": [1, 0, 1], "radius": 3.0}}], "instruction": {{"instruction_text": "go", "instruction_tokens": [1]}}{extra}}}"#
    )
}

#[test]
fn malformed_files_name_file_episode_and_field() {
    let dir = tempfile::tempdir().expect("tmp");
    // Truncated gzip.
    let good = dir.path().join("good.json.gz");
    gz(
        &good,
        &format!(
            r#"{{"episodes": [{}], "instruction_vocab": {VOCAB}}}"#,
            episode("")
        ),
    );
    assert_eq!(read_split(&good).expect("good file").episodes.len(), 1);
    let bytes = std::fs::read(&good).expect("read");
    let cut = dir.path().join("cut.json.gz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let e = read_split(&cut).expect_err("truncated");
    assert!(
        matches!(e, DataError::Decode { .. }) && e.to_string().contains("cut.json.gz"),
        "{e}"
    );

    // Missing field: drop `goals`' radius.
    let missing = dir.path().join("missing.json.gz");
    let ep = episode("").replace(r#", "radius": 3.0"#, "");
    gz(
        &missing,
        &format!(r#"{{"episodes": [{}], "instruction_vocab": {VOCAB}}}"#, ep),
    );
    let e = read_split(&missing).expect_err("missing field").to_string();
    assert!(
        e.contains("missing.json.gz")
            && e.contains("episode_id 7")
            && e.contains("goals[0].radius")
            && e.contains("missing"),
        "{e}"
    );

    // Wrong type: start_position as a string, in the second episode.
    let wrong = dir.path().join("wrong.json.gz");
    let ep2 = episode("")
        .replace(r#""episode_id": 7"#, r#""episode_id": 8"#)
        .replace("[0, 0, 0]", r#""here""#);
    gz(
        &wrong,
        &format!(
            r#"{{"episodes": [{}, {}], "instruction_vocab": {VOCAB}}}"#,
            episode(""),
            ep2
        ),
    );
    let e = read_split(&wrong).expect_err("wrong type").to_string();
    assert!(
        e.contains("wrong.json.gz")
            && e.contains("episode #1")
            && e.contains("episode_id 8")
            && e.contains("start_position"),
        "{e}"
    );

    // Invalid value: a non-unit quaternion.
    let quat = dir.path().join("quat.json.gz");
    gz(
        &quat,
        &format!(
            r#"{{"episodes": [{}], "instruction_vocab": {VOCAB}}}"#,
            episode("").replace("[0, 0, 0, 1]", "[0, 0, 0, 2]")
        ),
    );
    let e = read_split(&quat).expect_err("bad quaternion").to_string();
    assert!(
        e.contains("start_rotation") && e.contains("unit quaternion"),
        "{e}"
    );

    // Not gzip at all.
    let plain = dir.path().join("plain.json.gz");
    std::fs::write(&plain, "{}").expect("write");
    assert!(read_split(&plain)
        .expect_err("not gzip")
        .to_string()
        .contains("gzip"));

    // A gt file with a bad action id.
    let gt = dir.path().join("x_gt.json.gz");
    gz(
        &gt,
        r#"{"3": {"locations": [[0,0,0]], "forward_steps": 0, "actions": [9]}}"#,
    );
    let e = read_gt(&gt).expect_err("bad action").to_string();
    assert!(
        e.contains("x_gt.json.gz") && e.contains("\"3\"") && e.contains("actions[0]"),
        "{e}"
    );
}
