//! What a high-level policy chooses from: STOP at the current node, or a ghost node of the
//! topological map to walk to (ETPNav's action space: the stop token and the ghosts).
//!
//! Files, prompts and traces spell a slot as its id: `stop`, or the ghost's id (`g3`). That
//! spelling lives here only; everything else holds the typed value.

use serde::{Deserialize, Serialize};
use std::borrow::Borrow;
use std::fmt;
use std::str::FromStr;

/// How STOP is spelled in files, prompts and traces.
const STOP_ID: &str = "stop";

/// A ghost node's id in the topological map (`g0`, `g1`, … in order of creation).
///
/// Ordered as its text, as the map's ghost table always was, so iteration (and so every
/// decision and file) keeps its order.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct GhostId(String);

impl GhostId {
    /// The `n`-th ghost a map creates.
    pub fn nth(n: usize) -> Self {
        Self(format!("g{n}"))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Why a text is not a ghost id or a slot.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0:?} is not a slot id (`stop` or a ghost id such as `g3`)")]
pub struct SlotIdError(pub String);

impl FromStr for GhostId {
    type Err = SlotIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.strip_prefix('g') {
            Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
                Ok(Self(s.to_string()))
            }
            _ => Err(SlotIdError(s.to_string())),
        }
    }
}

impl TryFrom<String> for GhostId {
    type Error = SlotIdError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<GhostId> for String {
    fn from(g: GhostId) -> Self {
        g.0
    }
}

/// Lets a `BTreeMap<GhostId, _>` be read with a `&str` (the order is the same).
impl Borrow<str> for GhostId {
    fn borrow(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for GhostId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// One choice of a high-level policy.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Slot {
    /// Stop where the agent stands (the episode ends at the best stop node).
    Stop,
    /// Walk to this ghost.
    Ghost(GhostId),
}

impl Slot {
    /// The slot's id as files and prompts spell it.
    pub fn as_str(&self) -> &str {
        match self {
            Slot::Stop => STOP_ID,
            Slot::Ghost(g) => g.as_str(),
        }
    }

    pub fn is_stop(&self) -> bool {
        matches!(self, Slot::Stop)
    }

    /// The ghost, when the slot is one.
    pub fn ghost(&self) -> Option<&GhostId> {
        match self {
            Slot::Stop => None,
            Slot::Ghost(g) => Some(g),
        }
    }
}

impl From<GhostId> for Slot {
    fn from(g: GhostId) -> Self {
        Slot::Ghost(g)
    }
}

impl FromStr for Slot {
    type Err = SlotIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == STOP_ID {
            Ok(Slot::Stop)
        } else {
            s.parse().map(Slot::Ghost)
        }
    }
}

impl TryFrom<String> for Slot {
    type Error = SlotIdError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Slot> for String {
    fn from(s: Slot) -> Self {
        match s {
            Slot::Stop => STOP_ID.to_string(),
            Slot::Ghost(g) => g.0,
        }
    }
}

impl fmt::Display for Slot {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_read_and_write_as_their_ids() {
        let slots = vec![Slot::Stop, Slot::Ghost(GhostId::nth(12))];
        let json = serde_json::to_string(&slots).expect("json");
        assert_eq!(json, r#"["stop","g12"]"#);
        let back: Vec<Slot> = serde_json::from_str(&json).expect("read");
        assert_eq!(back, slots);
        for bad in ["STOP", "g", "g1x", "12", ""] {
            assert!(bad.parse::<Slot>().is_err(), "{bad:?} parsed");
            assert!(serde_json::from_str::<Slot>(&format!("{bad:?}")).is_err());
        }
    }

    #[test]
    fn ghost_ids_keep_the_text_order_of_the_map() {
        // `g10` sorts before `g2`, as the map's string keys always did.
        let mut ids = vec![GhostId::nth(2), GhostId::nth(10), GhostId::nth(1)];
        ids.sort();
        let text: Vec<&str> = ids.iter().map(GhostId::as_str).collect();
        assert_eq!(text, ["g1", "g10", "g2"]);
        let map: std::collections::BTreeMap<GhostId, u8> = ids.into_iter().zip(0..).collect();
        assert_eq!(map.get("g10"), Some(&1));
    }
}
