use serde::{Deserialize, Serialize};

/// The four low-level actions of VLN-CE, with Habitat's integer ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Action {
    Stop,
    MoveForward,
    TurnLeft,
    TurnRight,
}

impl Action {
    /// Habitat / VLN-CE action id (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT), as the
    /// `actions` lists of the `*_gt.json.gz` files store them.
    pub fn id(self) -> u8 {
        match self {
            Action::Stop => 0,
            Action::MoveForward => 1,
            Action::TurnLeft => 2,
            Action::TurnRight => 3,
        }
    }

    /// Inverse of [`Action::id`].
    pub fn from_id(id: u8) -> Option<Action> {
        Some(match id {
            0 => Action::Stop,
            1 => Action::MoveForward,
            2 => Action::TurnLeft,
            3 => Action::TurnRight,
            _ => return None,
        })
    }
}

/// Sizes of the low-level actions. Defaults are VLN-CE's (0.25 m, 15°) and its 500-action
/// episode limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionConfig {
    pub forward_step_m: f64,
    pub turn_angle_deg: f64,
    /// Episode ends after this many low-level actions (STOP included). VLN-CE: 500.
    pub max_steps: usize,
}

impl Default for ActionConfig {
    fn default() -> Self {
        Self {
            forward_step_m: 0.25,
            turn_angle_deg: 15.0,
            max_steps: 500,
        }
    }
}

impl ActionConfig {
    pub fn turn_angle_rad(&self) -> f64 {
        self.turn_angle_deg.to_radians()
    }
}
