//! Fuzz-style: the episode, gt, LiDAR scan and checkpoint readers fed seeded random mutations of
//! real files (a generated dataset, rendered scans, the shipped checkpoints). For every case:
//! no panic; an error names the file it read; a mutation that keeps the content (whitespace,
//! re-encoding) reads to the clean result; any other accepted input holds the reader's
//! guarantees (unique ids, finite numbers, goals on every episode, finite waypoints).

use clash_core::{ActionConfig, LidarScan, Pose, SensorConfig, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use std::io::Read;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::Arc;

mod common;
use common::{copy_dir, generate};

const SMALL: &str = r#"{
  "scene_sets": [["train", 2], ["val_unseen", 2], ["test", 1]],
  "splits": [
    {"name": "train", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_seen", "scene_set": "train", "paths_per_scene": 2, "hide_goals": false},
    {"name": "val_unseen", "scene_set": "val_unseen", "paths_per_scene": 5, "hide_goals": false},
    {"name": "test", "scene_set": "test", "paths_per_scene": 2, "hide_goals": true}
  ]
}"#;

fn gunzip(p: &Path) -> String {
    let mut s = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(p).expect("open"))
        .read_to_string(&mut s)
        .expect("gunzip");
    s
}

const ALPHABET: &[u8] = b"{}[]\",:0123456789-.eEabcnrtul ";

/// One random edit of JSON text: a replaced byte, a deleted or duplicated range, a cut, or a
/// value changed in the tree. `None` for the content-keeping edits (whitespace).
fn mutate_text(text: &str, rng: &mut ChaCha8Rng) -> (String, bool) {
    let b = text.as_bytes();
    let n = b.len();
    let at = rng.gen_range(0..n);
    let span = rng.gen_range(1..64).min(n - at);
    let bytes: Vec<u8> = match rng.gen_range(0..6) {
        0 => {
            // Re-indented: the same content.
            let v: Value = serde_json::from_str(text).expect("clean json");
            let pretty = serde_json::to_string_pretty(&v).expect("pretty");
            return (pretty, true);
        }
        1 => {
            let mut v = b.to_vec();
            v[at] = ALPHABET[rng.gen_range(0..ALPHABET.len())];
            v
        }
        2 => [&b[..at], &b[at + span..]].concat(),
        3 => b[..at].to_vec(),
        4 => [&b[..at + span], &b[at..]].concat(),
        _ => {
            let mut v: Value = serde_json::from_str(text).expect("clean json");
            mutate_value(&mut v, rng);
            return (v.to_string(), false);
        }
    };
    (String::from_utf8_lossy(&bytes).into_owned(), false)
}

/// Change one node of a JSON tree: a number made negative, huge, zero or a string; a string
/// emptied; an array emptied or shortened; a key removed or an unknown one added.
fn mutate_value(v: &mut Value, rng: &mut ChaCha8Rng) {
    // Walk down a random path (read-only), then change the node at its JSON pointer.
    let mut ptr = String::new();
    let mut at: &Value = v;
    for _ in 0..rng.gen_range(0..8) {
        let (key, next) = match at {
            Value::Object(m) if !m.is_empty() => {
                let (k, n) = m.iter().nth(rng.gen_range(0..m.len())).expect("entry");
                (k.replace('~', "~0").replace('/', "~1"), n)
            }
            Value::Array(a) if !a.is_empty() => {
                let k = rng.gen_range(0..a.len());
                (k.to_string(), &a[k])
            }
            _ => break,
        };
        if !rng.gen_bool(0.8) {
            break;
        }
        ptr.push('/');
        ptr.push_str(&key);
        at = next;
    }
    let Some(node) = v.pointer_mut(&ptr) else {
        return;
    };
    match node {
        Value::Number(_) => {
            *node = match rng.gen_range(0..5) {
                0 => (-1.0).into(),
                1 => 1e300.into(),
                2 => 0.into(),
                3 => "NaN".into(),
                _ => Value::Null,
            }
        }
        Value::String(s) => {
            *node = if rng.gen_bool(0.5) {
                Value::String(String::new())
            } else {
                s.len().into()
            }
        }
        Value::Array(a) => {
            if rng.gen_bool(0.5) {
                a.clear();
            } else {
                a.pop();
            }
        }
        Value::Object(m) => {
            if rng.gen_bool(0.5) && !m.is_empty() {
                let k = m.keys().nth(rng.gen_range(0..m.len())).cloned();
                if let Some(k) = k {
                    m.remove(&k);
                }
            } else {
                m.insert("unexpected".into(), 1.into());
            }
        }
        _ => *node = 7.into(),
    }
}

fn finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|x| x.is_finite())
}

/// Run `f` on `cases` mutations of `clean` written to `path`; returns how many were accepted.
fn fuzz<T: PartialEq + std::fmt::Debug>(
    clean: &str,
    path: &Path,
    cases: usize,
    seed: u64,
    read: &dyn Fn(&Path) -> Result<T, String>,
    holds: &dyn Fn(&T) -> Result<(), String>,
) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let reference = read_clean(clean, path, read);
    let mut accepted = 0;
    for case in 0..cases {
        let (text, same) = mutate_text(clean, &mut rng);
        std::fs::write(path, &text).expect("write");
        let got = catch_unwind(AssertUnwindSafe(|| read(path)))
            .unwrap_or_else(|_| panic!("case {case}: panic on {}", preview(&text)));
        match got {
            Err(e) => {
                assert!(!same, "case {case}: whitespace refused: {e}");
                assert!(
                    e.contains(&path.display().to_string()),
                    "case {case}: error does not name the file: {e}"
                );
            }
            Ok(v) => {
                accepted += 1;
                if same {
                    assert_eq!(v, reference, "case {case}: whitespace changed the result");
                }
                holds(&v).unwrap_or_else(|e| panic!("case {case}: {e}: {}", preview(&text)));
            }
        }
    }
    accepted
}

fn read_clean<T>(clean: &str, path: &Path, read: &dyn Fn(&Path) -> Result<T, String>) -> T {
    std::fs::write(path, clean).expect("write");
    read(path).expect("the clean file reads")
}

fn preview(s: &str) -> String {
    s.chars().take(300).collect()
}

#[test]
fn episode_and_gt_readers_survive_mutations() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = generate(tmp.path(), SMALL, 9);
    let split_text = gunzip(&data.join("val_unseen/val_unseen.json.gz"));
    let gt_text = gunzip(&data.join("val_unseen/val_unseen_gt.json.gz"));
    let clean = clash_data::read_split(&data.join("val_unseen/val_unseen.json.gz"))
        .expect("clean split")
        .episodes;

    let path = tmp.path().join("val_unseen.json");
    let accepted = fuzz(
        &split_text,
        &path,
        1500,
        1,
        &|p| clash_data::read_split(p).map_err(|e| e.to_string()),
        &|s| {
            let mut ids = std::collections::BTreeSet::new();
            for e in &s.episodes {
                if !ids.insert(e.episode_id) {
                    return Err(format!("duplicate id {}", e.episode_id));
                }
                if !finite3(&e.start_position) || e.goals.is_empty() {
                    return Err(format!("episode {} not scoreable", e.episode_id));
                }
                if e.goals
                    .iter()
                    .any(|g| !finite3(&g.position) || g.radius <= 0.0)
                {
                    return Err(format!("episode {}: bad goal", e.episode_id));
                }
            }
            Ok(())
        },
    );
    assert!(
        accepted > 100,
        "only {accepted} accepted: the mutations are too harsh"
    );

    let gt_path = tmp.path().join("val_unseen_gt.json");
    let accepted = fuzz(
        &gt_text,
        &gt_path,
        1500,
        2,
        &|p| {
            let gt = clash_data::read_gt(p).map_err(|e| e.to_string())?;
            clash_data::check_gt_matches(p, &clean, &gt).map_err(|e| e.to_string())?;
            Ok(gt)
        },
        &|gt| {
            for (id, g) in gt {
                if g.locations.is_empty() || !g.locations.iter().all(finite3) {
                    return Err(format!("gt {id}: bad locations"));
                }
            }
            Ok(())
        },
    );
    assert!(accepted > 100, "only {accepted} accepted");

    // Gzip damage: cut or flipped bytes of the compressed file.
    let gz = std::fs::read(data.join("val_unseen/val_unseen.json.gz")).expect("gz");
    let p = tmp.path().join("val_unseen.json.gz");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for case in 0..300 {
        let mut b = gz.clone();
        if case % 2 == 0 {
            b.truncate(rng.gen_range(0..b.len()));
        } else {
            let k = rng.gen_range(0..b.len());
            b[k] ^= 1 << rng.gen_range(0..8);
        }
        std::fs::write(&p, &b).expect("write");
        let r = catch_unwind(|| clash_data::read_split(&p).map(|s| s.episodes))
            .unwrap_or_else(|_| panic!("gzip case {case}: panic"));
        match r {
            Err(e) => assert!(e.to_string().contains("val_unseen.json.gz"), "{e}"),
            Ok(eps) => assert_eq!(eps, clean, "gzip case {case}: damage read as other content"),
        }
    }
}

#[test]
fn the_lidar_predictor_survives_mutated_scans() {
    use clash_waypoints::lidar::{LidarConfig, LidarWaypointPredictor};
    use clash_world::house::{generate_house, HouseConfig};
    use clash_world::{SceneLibrary, WorldEnv};
    let pred = LidarWaypointPredictor::new(LidarConfig::default()).expect("predictor");
    let house = generate_house("fuzz", 4, &HouseConfig::default());
    let name = house.name.clone();
    let lib = Arc::new(SceneLibrary::from_scenes(vec![house], Default::default()));
    let world = lib.get(&name).expect("world");
    let fp = world.scene.footprint;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut scans: Vec<(LidarScan, Pose)> = Vec::new();
    while scans.len() < 5 {
        let p = glam::DVec2::new(
            fp.min[0] + rng.gen::<f64>() * fp.width(),
            fp.min[1] + rng.gen::<f64>() * fp.depth(),
        );
        if !world.nav.is_navigable(p) {
            continue;
        }
        let pose = Pose::new(Vec3::new(p.x, 0.0, p.y), rng.gen::<f64>() * 6.0);
        let mut env = WorldEnv::new(
            lib.clone(),
            SensorConfig::default(),
            ActionConfig::default(),
        );
        env.place(&name, pose).expect("place");
        scans.push((env.render_lidar().expect("scan"), pose));
    }
    let weird = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -1.0,
        0.0,
        1e30,
        f32::MIN_POSITIVE,
    ];
    for case in 0..2000 {
        let (mut scan, mut pose) = scans[case % scans.len()].clone();
        let rays = scan.ranges_m.len();
        match rng.gen_range(0..7) {
            0 => {
                for _ in 0..rng.gen_range(1..rays) {
                    let k = rng.gen_range(0..rays);
                    scan.ranges_m[k] = weird[rng.gen_range(0..weird.len())];
                }
            }
            1 => {
                let v = weird[rng.gen_range(0..weird.len())];
                scan.ranges_m.iter_mut().for_each(|r| *r = v);
            }
            2 => scan.ranges_m.truncate(rng.gen_range(0..rays)),
            3 => {
                scan.angle_increment_rad =
                    [0.0, -0.01, f64::NAN, f64::INFINITY, 10.0, 1e-9][rng.gen_range(0..6)]
            }
            4 => {
                scan.range_min_m = [f64::NAN, -1.0, 50.0, f64::INFINITY][rng.gen_range(0..4)];
                scan.range_max_m = [f64::NAN, 0.0, 0.05, f64::INFINITY][rng.gen_range(0..4)];
            }
            5 => {
                pose = Pose::new(
                    Vec3::new(f64::NAN, 0.0, pose.position.z),
                    [f64::NAN, f64::INFINITY, 1e12][rng.gen_range(0..3)],
                )
            }
            _ => {
                let extra = rng.gen_range(1..400);
                scan.ranges_m
                    .extend((0..extra).map(|_| rng.gen_range(0.0f32..20.0)));
            }
        }
        let r = catch_unwind(AssertUnwindSafe(|| pred.predict(&scan, &pose)))
            .unwrap_or_else(|_| panic!("scan case {case}: panic"));
        if let Ok(out) = r {
            for w in &out.waypoints {
                assert!(
                    w.distance_m.is_finite() && w.heading_rad.is_finite(),
                    "scan case {case}: a non-finite waypoint {w:?}"
                );
            }
        }
    }
}

/// Mutations of a checkpoint's config.json and damage to its weight file: the loader never
/// panics, and its errors name the checkpoint.
fn fuzz_checkpoint<T>(
    shipped: &Path,
    weights: &str,
    cases: usize,
    seed: u64,
    load: &dyn Fn(&Path) -> Result<T, String>,
) {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().join("ckpt");
    copy_dir(shipped, &dir);
    let cfg_path = dir.join("config.json");
    let clean_cfg = std::fs::read_to_string(&cfg_path).expect("config");
    let clean_w = std::fs::read(dir.join(weights)).expect("weights");
    load(&dir).expect("the clean checkpoint loads");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for case in 0..cases {
        let weight_case = case % 4 == 3;
        if weight_case {
            let mut b = clean_w.clone();
            match rng.gen_range(0..3) {
                0 => b.truncate(rng.gen_range(0..b.len())),
                // The header: its length prefix and JSON.
                1 => {
                    let k = rng.gen_range(0..b.len().min(4096));
                    b[k] ^= 1 << rng.gen_range(0..8);
                }
                _ => b.truncate(rng.gen_range(0..64)),
            }
            std::fs::write(dir.join(weights), &b).expect("write");
        } else {
            let (text, _) = mutate_text(&clean_cfg, &mut rng);
            std::fs::write(&cfg_path, text).expect("write");
        }
        let r = catch_unwind(AssertUnwindSafe(|| load(&dir)))
            .unwrap_or_else(|_| panic!("checkpoint case {case}: panic"));
        if let Err(e) = r {
            assert!(
                e.contains(&dir.display().to_string()),
                "checkpoint case {case}: the error does not name the checkpoint: {e}"
            );
        }
        std::fs::write(&cfg_path, &clean_cfg).expect("restore");
        std::fs::write(dir.join(weights), &clean_w).expect("restore");
    }
}

#[test]
fn checkpoint_loaders_survive_mutations() {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    fuzz_checkpoint(
        &models.join("cwp-tiny"),
        "model.safetensors",
        600,
        5,
        &|d| {
            clash_cwp::LearnedWaypointPredictor::load(d)
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    fuzz_checkpoint(&models.join("rsmp-tiny"), "rsmp.safetensors", 60, 6, &|d| {
        clash_rsmp::Planner::load(d)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
}
