//! The on-disk sample cache gives back what was written (features rounded to f16), with each
//! path's instructions, and refuses a damaged or foreign file by name.

use clash_rsmp::cache::{read_key, read_samples, rounded, write_samples, CacheKey};
use clash_rsmp::sample::{CandSlot, NodeSlot, PlanSlot};
use clash_rsmp::{DecisionSample, RsmpError, TextStates};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::sync::Arc;

fn text(v: f32) -> Arc<TextStates> {
    Arc::new(TextStates {
        data: vec![v; 6],
        len: 2,
        dim: 3,
    })
}

fn sample(seed: u64) -> DecisionSample {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.gen_range(-3.0f32..3.0)).collect() };
    DecisionSample {
        text: text(0.0),
        views: v(12 * 5),
        cands: vec![CandSlot {
            interp: v(12),
            pos: [0.5; 10],
            node: Some(1),
            back: false,
        }],
        nodes: vec![
            NodeSlot {
                feature: v(5),
                ghost: false,
                step: 1,
                pos: [0.1; 7],
            },
            NodeSlot {
                feature: v(5),
                ghost: true,
                step: 0,
                pos: [0.2; 7],
            },
        ],
        pair_dist: v(9),
        slot_ids: vec![
            PlanSlot::Stop,
            PlanSlot::Visited("0".into()),
            PlanSlot::Ghost(clash_core::GhostId::nth(1)),
        ],
        start_pos: [0.3; 7],
        label: Some(2),
        weight: 1.0,
    }
}

fn key(dir: &Path, recipe: &str) -> CacheKey {
    let cnn = dir.join("cnn.safetensors");
    if !cnn.exists() {
        std::fs::write(&cnn, b"weights").expect("cnn");
    }
    CacheKey::new(&cnn, recipe).expect("key")
}

#[test]
fn samples_come_back_rounded_to_f16_with_every_instruction_of_their_path() {
    let dir = tempfile::tempdir().expect("tmp");
    let k = key(dir.path(), "r");
    let file = dir.path().join("c.bin");
    assert_eq!(read_key(&file).expect("no file is no key"), None);
    let written = vec![(7u64, sample(1)), (7, sample(2)), (9, sample(3))];
    write_samples(&file, &k, &written).expect("write");
    assert_eq!(read_key(&file).expect("key"), Some(k.clone()));
    // Path 7 has two instructions, path 9 one.
    let mut asked = Vec::new();
    let got = read_samples(&file, &k, &mut |id| {
        asked.push(id);
        Ok(if id == 7 {
            vec![text(1.0), text(2.0)]
        } else {
            vec![text(3.0)]
        })
    })
    .expect("read");
    assert_eq!(asked, [7, 7, 9]);
    assert_eq!(got.len(), 5);
    let want = |s: &DecisionSample, t: f32| DecisionSample {
        text: text(t),
        ..rounded(s)
    };
    assert_eq!(got[0], want(&written[0].1, 1.0));
    assert_eq!(got[1], want(&written[0].1, 2.0));
    assert_eq!(got[4], want(&written[2].1, 3.0));
    // f16 keeps about three decimal digits of these features, and no more.
    let (a, b) = (&written[0].1.views, &got[0].views);
    assert!(a
        .iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 2e-3 * x.abs().max(1e-3)));
    assert_ne!(a, b);
}

#[test]
fn a_foreign_damaged_or_truncated_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let k = key(dir.path(), "r");
    let file = dir.path().join("c.bin");
    write_samples(&file, &k, &[(1, sample(1)), (1, sample(2))]).expect("write");
    let one = |_: u64| -> Result<Vec<Arc<TextStates>>, RsmpError> { Ok(vec![text(0.0)]) };
    let err = |path: &Path, k: &CacheKey| {
        read_samples(path, k, &mut one.clone())
            .expect_err("must fail")
            .to_string()
    };
    // Another recipe, another CNN.
    let e = err(&file, &key(dir.path(), "other"));
    assert!(e.contains("c.bin") && e.contains("wanted"), "{e}");
    std::fs::write(dir.path().join("cnn.safetensors"), b"retrained").expect("cnn");
    let e = err(&file, &key(dir.path(), "r"));
    assert!(e.contains("written for CNN"), "{e}");
    // Cut short inside the second record.
    let bytes = std::fs::read(&file).expect("read");
    let cut = dir.path().join("cut.bin");
    std::fs::write(&cut, &bytes[..bytes.len() - 10]).expect("cut");
    let e = err(&cut, &k);
    assert!(e.contains("cut.bin") && e.contains("record 1 of 2"), "{e}");
    // Not a cache at all.
    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, b"{\"json\": true}").expect("junk");
    let e = err(&junk, &k);
    assert!(e.contains("junk.bin") && e.contains("magic"), "{e}");
    assert!(read_key(&junk).is_err());
}
