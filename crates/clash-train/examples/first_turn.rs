//! Diagnostic: at each episode's first decision, which side is the teacher's ghost on, by the
//! side the instruction's first clause names? `cargo run --release -p clash-train --example
//! first_turn -- DATA SPLIT N [CHECKPOINT]` (DATA: a dataset folder, e.g.
//! ~/.cache/clash/builtin-v3-seed0).
use clash_agent::rsmp::RsmpMode;
use clash_core::SensorConfig;
use clash_data::Dataset;
use clash_train::rollouts::rollouts;
use clash_world::SceneLibrary;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

fn first_word(text: &str) -> &'static str {
    let clause = text
        .to_lowercase()
        .split(['.', ','])
        .next()
        .unwrap_or("")
        .to_string();
    for w in clause.split_whitespace() {
        match w {
            "left" => return "left",
            "right" => return "right",
            "around" => return "around",
            _ => {}
        }
    }
    "other"
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let data = PathBuf::from(a.get(1).ok_or_else(|| anyhow::anyhow!("DATA"))?);
    let split = a.get(2).map_or("val_unseen", String::as_str);
    let n: usize = a.get(3).map_or(Ok(200), |s| s.parse())?;
    let ckpt = a
        .get(4)
        .map(PathBuf::from)
        .unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    let planner = clash_agent::load_planner(&ckpt)?;
    let eps = Dataset::new(&data).split(split)?.episodes;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    // word → (left, right, stop, no candidate, planner agrees)
    let mut t: BTreeMap<&str, [usize; 5]> = BTreeMap::new();
    for ep in eps.iter().take(n) {
        let got = rollouts(
            &planner,
            &lib,
            SensorConfig::default(),
            std::slice::from_ref(ep),
            RsmpMode::Dagger { teacher_prob: 1.0 },
            clash_agent::rsmp::TEACHER_STOP_M,
            1,
            "first",
            &clash_train::Silent,
        )?
        .samples;
        let Some(s) = got.first() else { continue };
        let Some(label) = s.label else { continue };
        let row = t
            .entry(first_word(&ep.instruction.instruction_text))
            .or_default();
        let p = planner.probabilities(s)?;
        let best = (0..p.len()).max_by(|&x, &y| p[x].total_cmp(&p[y]));
        row[4] += usize::from(best == Some(label as usize));
        if label == 0 {
            row[2] += 1;
            continue;
        }
        match s.cands.iter().find(|c| c.node == Some(label as usize - 1)) {
            Some(c) if c.pos[0] > 0.0 => row[0] += 1,
            Some(_) => row[1] += 1,
            None => row[3] += 1,
        }
    }
    println!("| first clause says | teacher's ghost left | right | stop | not a candidate | planner agrees |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (w, r) in &t {
        println!(
            "| {w} | {} | {} | {} | {} | {} |",
            r[0], r[1], r[2], r[3], r[4]
        );
    }
    Ok(())
}
