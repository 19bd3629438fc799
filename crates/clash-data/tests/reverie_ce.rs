//! The REVERIE-CE reader on small files written to the schema of the public release (the
//! Dynam3D / g3D-LF conversion: per-scene training lists, one val_unseen file, gt keyed by
//! episode id). The release itself is not on this machine.

use clash_core::TaskStyle;
use clash_data::Dataset;
use serde_json::{json, Value};
use std::path::Path;

fn ep(id: Value, scan: &str, extra: Value) -> Value {
    let mut e = json!({
        "episode_id": id,
        "scene_id": format!("mp3d/{scan}/{scan}.glb"),
        "start_position": [1.0, 0.17, -2.0],
        "start_rotation": [0.0, 0.6, 0.0, 0.8],
        "info": {"geodesic_distance": 9.5},
        "goals": [{"position": [4.5, 0.17, 1.2], "radius": 3.0}],
        "instruction": {"instruction_text": "Go to the laundry room and bring me the blue cushion"},
        "reference_path": [[1.0, 0.17, -2.0], [3.0, 0.17, 0.0], [4.5, 0.17, 1.2]]
    });
    if let (Some(o), Some(x)) = (e.as_object_mut(), extra.as_object()) {
        for (k, v) in x {
            o.insert(k.clone(), v.clone());
        }
    }
    e
}

fn write(dir: &Path, rel: &str, v: &Value) {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
    std::fs::write(p, serde_json::to_string(v).expect("json")).expect("write");
}

fn gt(ids: &[u64]) -> Value {
    let mut m = serde_json::Map::new();
    for id in ids {
        m.insert(
            id.to_string(),
            json!({"locations": [[1.0, 0.17, -2.0], [4.5, 0.17, 1.2]], "forward_steps": 1, "actions": [1, 0]}),
        );
    }
    Value::Object(m)
}

#[test]
fn reads_the_release_layout() {
    let d = tempfile::tempdir().expect("tmp");
    // Training: one list per scene, string ids, no trajectory ids or tokens, an extra field.
    write(
        d.path(),
        "reverie_training_data/scanB.json",
        &json!([ep(json!("12"), "scanB", json!({"heading": 1.2}))]),
    );
    write(
        d.path(),
        "reverie_training_data/scanA.json",
        &json!([
            ep(json!("10"), "scanA", json!({"heading": 0.3})),
            ep(json!(11), "scanA", json!({"trajectory_id": 4}))
        ]),
    );
    // val_unseen: an object with `episodes`, object fields on one episode, and its gt.
    write(
        d.path(),
        "reverie_val_unseen_data.json",
        &json!({"episodes": [
            ep(json!(50001), "scanC", json!({"objId": 66, "object_category": "cushion", "object_position": [4.9, 0.6, 1.0]})),
            ep(json!(50002), "scanC", json!({}))
        ]}),
    );
    write(d.path(), "reverie_val_unseen_gt.json", &gt(&[50001, 50002]));

    let ds = Dataset::new(d.path());
    let train = ds.split("train").expect("train");
    // Files in name order: scanA's two, then scanB's.
    let ids: Vec<u64> = train.episodes.iter().map(|e| e.episode_id).collect();
    assert_eq!(ids, vec![10, 11, 12]);
    assert_eq!(
        train.episodes[0].trajectory_id, 10,
        "missing trajectory id: the episode id"
    );
    assert_eq!(train.episodes[1].trajectory_id, 4);
    assert_eq!(train.episodes[0].scene_id, "mp3d/scanA/scanA.glb");
    assert!(train.episodes[0].instruction.instruction_tokens.is_empty());
    assert_eq!(train.episodes[0].goals[0].position, [4.5, 0.17, 1.2]);
    assert_eq!(
        train.episodes[0].info.as_ref().map(|i| i.geodesic_distance),
        Some(9.5)
    );
    assert!(
        ds.gt("train").expect("gt").is_none(),
        "the release has no train gt"
    );
    let reader = clash_data::read_reverie_ce_split(d.path(), "train").expect("train");
    assert_eq!(
        reader.ignored_fields.get("heading"),
        Some(&2),
        "{:?}",
        reader.ignored_fields
    );

    let val = ds.split("val_unseen").expect("val");
    assert_eq!(val.episodes.len(), 2);
    let e = &val.episodes[0];
    assert_eq!(e.obj_id, Some(66));
    assert_eq!(e.object_category.as_deref(), Some("cushion"));
    assert_eq!(e.object_position, Some([4.9, 0.6, 1.0]));
    assert_eq!(e.style(), TaskStyle::Reverie);
    assert_eq!(val.episodes[1].style(), TaskStyle::R2r);
    let g = ds.gt("val_unseen").expect("gt").expect("present");
    assert_eq!(g.len(), 2);
    clash_data::check_gt_matches(
        &d.path().join("reverie_val_unseen_gt.json"),
        &val.episodes,
        &g,
    )
    .expect("gt matches");
}

#[test]
fn bad_release_files_name_the_file_the_episode_and_the_field() {
    let d = tempfile::tempdir().expect("tmp");
    let mut bad = ep(json!(7), "scanA", json!({}));
    bad["start_rotation"] = json!([0.0, 1.0]);
    write(d.path(), "reverie_val_unseen_data.json", &json!([bad]));
    let e = Dataset::new(d.path())
        .split("val_unseen")
        .expect_err("short quaternion")
        .to_string();
    assert!(
        e.contains("reverie_val_unseen_data.json")
            && e.contains("episode_id 7")
            && e.contains("start_rotation"),
        "{e}"
    );
    // Object fields come together.
    write(
        d.path(),
        "reverie_val_unseen_data.json",
        &json!([ep(json!(7), "scanA", json!({"objId": 3}))]),
    );
    let e = Dataset::new(d.path())
        .split("val_unseen")
        .expect_err("objId alone")
        .to_string();
    assert!(
        e.contains("object_category") && e.contains("object_position"),
        "{e}"
    );
    // Ids are unique over the split, across the per-scene files.
    write(
        d.path(),
        "reverie_training_data/a.json",
        &json!([ep(json!(1), "a", json!({}))]),
    );
    write(
        d.path(),
        "reverie_training_data/b.json",
        &json!([ep(json!("1"), "b", json!({}))]),
    );
    let e = Dataset::new(d.path())
        .split("train")
        .expect_err("duplicate")
        .to_string();
    assert!(e.contains("b.json") && e.contains("duplicate"), "{e}");
    // A string id that is not a number.
    write(
        d.path(),
        "reverie_val_unseen_data.json",
        &json!([ep(json!("x1"), "scanA", json!({}))]),
    );
    let e = Dataset::new(d.path())
        .split("val_unseen")
        .expect_err("bad id")
        .to_string();
    assert!(e.contains("episode_id") && e.contains("x1"), "{e}");
}
