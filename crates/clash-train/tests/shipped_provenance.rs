//! The shipped DD-PPO checkpoints say how they were made in the trainer's typed record, and
//! the record adds up: the frames are updates × envs × rollout steps of its own config.

use clash_train::ddppo::{Provenance, TrainState, STATE_FILE};
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Deserialize)]
struct WithProvenance {
    provenance: Provenance,
}

fn read<T: serde::de::DeserializeOwned>(name: &str, file: &str) -> T {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .join(name)
        .join(file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

#[test]
fn shipped_ddppo_provenance_is_typed_and_consistent() {
    for (name, sliding) in [("ddppo-tiny", true), ("ddppo-tiny-no-sliding", false)] {
        let p = read::<WithProvenance>(name, clash_ddppo::checkpoint::CONFIG_FILE).provenance;
        let state: TrainState = read(name, STATE_FILE);
        // The older checkpoint's provenance predates the recorded settings.
        let cfg = p.train_config.unwrap_or(state.config);
        assert_eq!(cfg, state.config, "{name}: the same settings in both files");
        assert_eq!(p.frames, state.frames, "{name}");
        assert_eq!(
            p.updates, cfg.updates,
            "{name}: trained to its config's end"
        );
        assert_eq!(
            p.frames,
            (p.updates * cfg.envs * cfg.rollout_steps) as u64,
            "{name}: frames"
        );
        assert_eq!(cfg.sliding, sliding, "{name}");
        assert!(p.command.starts_with("clash train ddppo"), "{name}");
        assert_eq!(p.command.contains("--no-sliding"), !sliding, "{name}");
        assert!(p.train_scenes > 0 && p.train_seconds > 0.0, "{name}");
    }
}
