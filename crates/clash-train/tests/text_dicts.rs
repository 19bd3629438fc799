//! `--text-dicts contextual`: GOAT's text back-door dictionary, each direction and landmark
//! word's mean contextual state over the instructions, with its frequency as the prior.

use clash_rsmp::Planner;
use clash_train::rsmp::dicts::{contextual_text_backdoor, landmarks};
use std::path::Path;

#[test]
fn contextual_rows_are_each_words_mean_state_and_the_prior_its_share() {
    let planner =
        Planner::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny"))
            .expect("shipped planner");
    let texts = [
        "Turn left and walk into the kitchen.",
        "Go past the sofa, then turn left at the kitchen door.",
        "Walk straight through the hallway and stop.",
        "Leftover chairs: exit the bedroom.",
    ];
    let rcfg = &planner.config.rsmp;
    let d = contextual_text_backdoor(&planner.text, rcfg, &texts, planner.dicts.clone())
        .expect("dictionary");
    assert!(landmarks().contains(&"kitchen") && landmarks().contains(&"door"));

    // Independently: every "left" token that is a whole word, encoded in its own text.
    let dim = planner.text.hidden();
    let (mut sum, mut n) = (vec![0f32; dim], 0usize);
    for t in texts {
        let e = planner.text.encode(&[t]).expect("encode");
        let states = e.states.to_vec3::<f32>().expect("states");
        let tokens = planner.text.tokens(t).expect("tokens");
        for (i, tok) in tokens.iter().enumerate() {
            let whole = tokens.get(i + 1).is_none_or(|next| !next.starts_with("##"));
            if tok == "left" && whole {
                sum.iter_mut().zip(&states[0][i]).for_each(|(a, v)| *a += v);
                n += 1;
            }
        }
    }
    assert_eq!(n, 2, "\"Leftover\" is not \"left\"");
    let rows = d.text_backdoor.to_vec2::<f32>().expect("rows");
    let prior = d
        .text_backdoor_prior
        .as_ref()
        .expect("a prior")
        .to_vec1::<f32>()
        .expect("prior");
    assert_eq!(rows.len(), prior.len());
    assert!((prior.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    // Directions come first, in GOAT's order, and only the words that occur: "right" and
    // "down" … do not, so "left" is the first row.
    let left = &rows[0];
    for (a, s) in left.iter().zip(&sum) {
        assert!((a - s / n as f32).abs() < 1e-4, "{a} vs {}", s / n as f32);
    }
    // Directions: left 2, into, past, straight, through, stop, exit (8); landmarks: kitchen
    // 2, sofa, door, hallway, bedroom (6; "chairs" is not "chair").
    let total: f32 = 8.0 + 6.0;
    assert!((prior[0] - 2.0 / total).abs() < 1e-6, "{prior:?}");
    // The landmark mask: the 7 direction words that occur, then the 5 landmark words.
    let kinds = d
        .text_backdoor_is_landmark
        .as_ref()
        .expect("a landmark mask")
        .to_vec1::<f32>()
        .expect("mask");
    let mut want = vec![0f32; 7];
    want.extend([1f32; 5]);
    assert_eq!(kinds, want);
    d.check(rcfg).expect("fits the network");
    let mut split = rcfg.clone();
    split.causal.gated = true;
    split.causal.split_text_backdoor = true;
    d.check_complete(&split).expect("fits a split network");
}
